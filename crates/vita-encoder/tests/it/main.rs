//! The integration tests of `vita-encoder`, one binary.

mod fuzz;
mod load_errors;
mod parity;
mod video;
