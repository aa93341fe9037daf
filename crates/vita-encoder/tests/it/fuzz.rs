//! Byte fuzzing of the image-header reader and the decoder behind it (issue 35): PNG and JPEG
//! files with bytes overwritten and cut short must give a size, a picture or an error — never
//! a panic (libjpeg's fatal errors included), and never a decode of what a header merely
//! claims beyond the limit. Bounded: a fixed number of proptest cases, no failure files.

use proptest::prelude::*;
use vita_encoder::{decode_image_within, image_dimensions};
use vita_tests as common;

/// The limit the cases decode under: small, so that a header the mutation made huge is
/// refused, as a bomb is, and a picture it made small decodes quickly.
const MAX_PIXELS: u64 = 200_000;

fn files() -> Vec<Vec<u8>> {
    [
        "small_100x80.jpg",
        "gray_300x200.png",
        "rgba_320x240.png",
        "rgb16_200x150.png",
    ]
    .iter()
    .map(|name| std::fs::read(common::fixture("images").join(name)).unwrap())
    .collect()
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 1000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutated_images_give_a_size_a_picture_or_an_error(
        which in 0usize..4,
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut bytes = files().swap_remove(which);
        // Mostly the header (the first 1 KB), where the sizes and tables are.
        let head = bytes.len().min(1024);
        for (at, b) in edits {
            let i = at.index(head);
            bytes[i] = b;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        let _ = image_dimensions(&bytes);
        if let Ok(image) = decode_image_within(&bytes, MAX_PIXELS) {
            prop_assert!(u64::from(image.width()) * u64::from(image.height()) <= MAX_PIXELS);
        }
    }
}
