//! With the `learned` feature, bakes the libtorch folder into the tests' binaries as an rpath
//! (see build-support/link_libtorch.rs); without it there is nothing to link.

include!("../../build-support/link_libtorch.rs");

fn main() {
    link_libtorch();
}
