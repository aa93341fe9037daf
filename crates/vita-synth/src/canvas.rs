//! A tiny RGB rasterizer: filled rectangles, discs, rings and thick segments, plus camera
//! noise. Coordinates are in pixels, floating point.

use rand::RngCore;

/// An RGB image being drawn.
pub(crate) struct Canvas {
    pub(crate) w: usize,
    pub(crate) h: usize,
    pub(crate) data: Vec<u8>,
}

pub(crate) type Rgb = [u8; 3];

impl Canvas {
    pub(crate) fn new(w: usize, h: usize, background: Rgb) -> Self {
        let mut data = Vec::with_capacity(w * h * 3);
        for _ in 0..w * h {
            data.extend_from_slice(&background);
        }
        Canvas { w, h, data }
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills the pixels whose centers satisfy `inside`, within a bounding box.
    fn fill(
        &mut self,
        (x0, y0, x1, y1): (f32, f32, f32, f32),
        c: Rgb,
        inside: impl Fn(f32, f32) -> bool,
    ) {
        let (xa, xb) = (
            x0.floor().max(0.0) as i64,
            (x1.ceil() as i64).min(self.w as i64 - 1),
        );
        let (ya, yb) = (
            y0.floor().max(0.0) as i64,
            (y1.ceil() as i64).min(self.h as i64 - 1),
        );
        for y in ya..=yb {
            for x in xa..=xb {
                if inside(x as f32 + 0.5, y as f32 + 0.5) {
                    self.put(x, y, c);
                }
            }
        }
    }

    pub(crate) fn rect(&mut self, cx: f32, cy: f32, half_w: f32, half_h: f32, c: Rgb) {
        self.fill(
            (cx - half_w, cy - half_h, cx + half_w, cy + half_h),
            c,
            |x, y| (x - cx).abs() <= half_w && (y - cy).abs() <= half_h,
        );
    }

    pub(crate) fn disc(&mut self, cx: f32, cy: f32, r: f32, c: Rgb) {
        self.fill((cx - r, cy - r, cx + r, cy + r), c, |x, y| {
            (x - cx).powi(2) + (y - cy).powi(2) <= r * r
        });
    }

    pub(crate) fn ring(&mut self, cx: f32, cy: f32, r: f32, width: f32, c: Rgb) {
        self.fill((cx - r, cy - r, cx + r, cy + r), c, |x, y| {
            let d = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            d <= r && d >= r - width
        });
    }

    /// A segment of the given thickness.
    pub(crate) fn segment(
        &mut self,
        (ax, ay): (f32, f32),
        (bx, by): (f32, f32),
        thickness: f32,
        c: Rgb,
    ) {
        let (dx, dy) = (bx - ax, by - ay);
        let len2 = (dx * dx + dy * dy).max(1e-6);
        let r = thickness / 2.0;
        let bbox = (
            ax.min(bx) - r,
            ay.min(by) - r,
            ax.max(bx) + r,
            ay.max(by) + r,
        );
        self.fill(bbox, c, |x, y| {
            let t = (((x - ax) * dx + (y - ay) * dy) / len2).clamp(0.0, 1.0);
            let (px, py) = (ax + t * dx, ay + t * dy);
            (x - px).powi(2) + (y - py).powi(2) <= r * r
        });
    }

    /// Adds camera noise, uniform in `-amp..=amp`, to every channel (8 pixels' worth of
    /// randomness per generator call).
    pub(crate) fn noise(&mut self, rng: &mut impl RngCore, amp: i16) {
        if amp == 0 {
            return;
        }
        let span = (2 * amp + 1) as u16;
        // A SplitMix64 stream seeded from `rng`: noise needs speed, not cryptographic quality.
        let mut state = rng.next_u64();
        for chunk in self.data.chunks_mut(8) {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            let bits = (z ^ (z >> 31)).to_le_bytes();
            for (v, b) in chunk.iter_mut().zip(bits) {
                // A byte scaled to 0..span, shifted to -amp..=amp.
                let n = ((u16::from(b) * span) >> 8) as i16 - amp;
                *v = (*v as i16 + n).clamp(0, 255) as u8;
            }
        }
    }
}
