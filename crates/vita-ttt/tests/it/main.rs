//! The integration tests of `vita-ttt`, one binary.

mod head;
mod training;
