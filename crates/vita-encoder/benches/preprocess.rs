//! Decode and preprocess cost per frame, one thread: JPEG decode (libjpeg-turbo), the
//! PIL-exact resize + crop, and the [0,1]/mean/std conversion, on a 640×480 BridgeData-sized
//! JPEG (tests/fixtures/images/bridge_640x480.jpg).
//!
//!     cargo bench -p vita-encoder --bench preprocess

use std::hint::black_box;
use std::time::Instant;

use vita_encoder::{decode_image, resize_crop, to_chw};

fn best_ms<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    (0..5)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..reps {
                f();
            }
            start.elapsed().as_secs_f64() * 1e3 / reps as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/images/bridge_640x480.jpg"
    );
    let bytes = std::fs::read(path).unwrap();
    let image = decode_image(&bytes).unwrap();
    let cropped = resize_crop(&image, 224);
    let mean = [0.481_454_66, 0.457_827_5, 0.408_210_73];
    let std = [0.268_629_54, 0.261_302_6, 0.275_777_1];
    let decode = best_ms(50, || {
        black_box(decode_image(black_box(&bytes)).unwrap());
    });
    let resize = best_ms(50, || {
        black_box(resize_crop(black_box(&image), 224));
    });
    let chw = best_ms(200, || {
        black_box(to_chw(black_box(&cropped), mean, std));
    });
    println!("per 640x480 JPEG frame, one thread");
    println!("{:<32} {:>8}", "step", "ms");
    println!("{:<32} {:>8.3}", "decode (libjpeg-turbo, no SIMD)", decode);
    println!("{:<32} {:>8.3}", "resize 298x224 + crop (PIL)", resize);
    println!("{:<32} {:>8.3}", "to [3,224,224] f32, normalized", chw);
    println!("{:<32} {:>8.3}", "total", decode + resize + chw);
}
