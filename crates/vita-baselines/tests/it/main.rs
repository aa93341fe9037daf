//! The integration tests of `vita-baselines`, one binary.

mod learned;
mod properties;
