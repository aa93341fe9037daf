//! The end-to-end tests, one binary: the real `vita` binary (built on demand by
//! `vita_tests::vita_exe`) on data made here, and the `vita` library as a downstream crate
//! uses it.

mod encode;
mod eval;
mod hardening;
mod hostile;
mod layout;
mod lerobot;
mod library;
mod metaworld;
mod metrics;
mod overlay;
mod pretrain;
mod relabel;
mod serve;
