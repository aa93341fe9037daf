//! The integration tests of `vita-sampling`, one binary.

mod properties;
mod tensor;
