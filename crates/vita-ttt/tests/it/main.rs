//! The integration tests of `vita-ttt`, one binary.

mod head;
mod optim;
mod training;
