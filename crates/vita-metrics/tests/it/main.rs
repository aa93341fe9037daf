//! The integration tests of `vita-metrics`, one binary.

mod golden;
mod properties;
