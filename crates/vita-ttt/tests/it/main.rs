//! The integration tests of `vita-ttt`, one binary.

mod fused;
mod head;
mod optim;
mod training;
