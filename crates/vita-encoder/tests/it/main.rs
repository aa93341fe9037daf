//! The integration tests of `vita-encoder`, one binary.

mod load_errors;
mod parity;
mod video;
