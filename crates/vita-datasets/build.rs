//! Bakes the libtorch folder into the binary as an rpath (see build-support/link_libtorch.rs).

include!("../../build-support/link_libtorch.rs");

fn main() {
    link_libtorch();
}
