//! Bicubic resampling exactly as Pillow's `Image.resize(size, Image.BICUBIC)` computes it
//! (`libImaging/Resample.c`): a separable convolution with the a = -0.5 cubic, the support
//! widened by the scale when shrinking (antialiasing), coefficients in 22-bit fixed point, a
//! horizontal pass into an 8-bit buffer, then a vertical pass. Matching it operation for
//! operation makes our pixels equal to open_clip's (which resizes with PIL), not just close.

/// Pillow's `PRECISION_BITS` for 8-bit images.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's bicubic kernel (a = -0.5), support 2.
fn bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// For every output position: the first input index, how many inputs, and their fixed-point
/// weights (`precompute_coeffs` + `normalize_coeffs_8bpc`).
struct Coefficients {
    bounds: Vec<(usize, usize)>,
    ksize: usize,
    weights: Vec<i32>,
}

fn coefficients(in_size: usize, out_size: usize) -> Coefficients {
    let scale = in_size as f64 / out_size as f64;
    let filter_scale = scale.max(1.0);
    let support = 2.0 * filter_scale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut weights = vec![0i32; out_size * ksize];
    let mut k = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let inv = 1.0 / filter_scale;
        // C's (int) truncates toward zero.
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize - xmin;
        let mut total = 0.0;
        for (x, kx) in k.iter_mut().enumerate().take(xmax) {
            *kx = bicubic((x as f64 + xmin as f64 - center + 0.5) * inv);
            total += *kx;
        }
        let row = &mut weights[xx * ksize..(xx + 1) * ksize];
        for (w, &kx) in row.iter_mut().zip(&k).take(xmax) {
            let v = if total != 0.0 { kx / total } else { kx };
            let fixed = v * f64::from(1u32 << PRECISION_BITS);
            *w = if v < 0.0 {
                (fixed - 0.5) as i32
            } else {
                (fixed + 0.5) as i32
            };
        }
        bounds.push((xmin, xmax));
    }
    Coefficients {
        bounds,
        ksize,
        weights,
    }
}

/// `clip8`: drop the fraction bits and clamp to a byte.
fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// The horizontal pass over `rows` (each `w` pixels of `C` channels) into `out_w` pixels.
fn horizontal<const C: usize>(
    rows: &[u8],
    w: usize,
    out_w: usize,
    horiz: &Coefficients,
) -> Vec<u8> {
    let half = 1i32 << (PRECISION_BITS - 1);
    let mut temp = vec![0u8; rows.len() / w * out_w];
    for (src, dst) in rows
        .chunks_exact(w * C)
        .zip(temp.chunks_exact_mut(out_w * C))
    {
        for (xx, &(xmin, xlen)) in horiz.bounds.iter().enumerate() {
            let k = &horiz.weights[xx * horiz.ksize..xx * horiz.ksize + xlen];
            let window = &src[xmin * C..(xmin + xlen) * C];
            let mut acc = [half; C];
            for (px, &kx) in window.chunks_exact(C).zip(k) {
                for c in 0..C {
                    acc[c] += i32::from(px[c]) * kx;
                }
            }
            for c in 0..C {
                dst[xx * C + c] = clip8(acc[c]);
            }
        }
    }
    temp
}

/// Resizes an interleaved 8-bit image of `channels` channels from `w × h` to `out_w × out_h`.
pub(crate) fn resize_bicubic(
    data: &[u8],
    (w, h): (usize, usize),
    channels: usize,
    (out_w, out_h): (usize, usize),
) -> Vec<u8> {
    debug_assert_eq!(data.len(), w * h * channels);
    let need_horizontal = out_w != w;
    let need_vertical = out_h != h;
    let vert = coefficients(h, out_h);
    let horiz = coefficients(w, out_w);
    let half = 1i32 << (PRECISION_BITS - 1);

    // Horizontal pass over the rows the vertical pass will read.
    let (rows_first, rows_last) = if need_vertical {
        let (first, _) = vert.bounds[0];
        let (last_min, last_len) = vert.bounds[out_h - 1];
        (first, last_min + last_len)
    } else {
        (0, h)
    };
    let (temp, temp_w) = if need_horizontal {
        let rows = &data[rows_first * w * channels..rows_last * w * channels];
        let temp = match channels {
            1 => horizontal::<1>(rows, w, out_w, &horiz),
            2 => horizontal::<2>(rows, w, out_w, &horiz),
            3 => horizontal::<3>(rows, w, out_w, &horiz),
            4 => horizontal::<4>(rows, w, out_w, &horiz),
            n => panic!("resize_bicubic: {n} channels (1 to 4 supported)"),
        };
        (temp, out_w)
    } else {
        (
            data[rows_first * w * channels..rows_last * w * channels].to_vec(),
            w,
        )
    };
    if !need_vertical {
        return temp;
    }
    let mut out = vec![0u8; out_w * out_h * channels];
    let stride = temp_w * channels;
    // Row by row, accumulating whole input rows: contiguous reads the compiler vectorizes.
    let mut acc = vec![0i32; stride];
    for (yy, &(ymin, ylen)) in vert.bounds.iter().enumerate() {
        let k = &vert.weights[yy * vert.ksize..yy * vert.ksize + ylen];
        let ymin = ymin - rows_first;
        acc.fill(half);
        for (y, &ky) in k.iter().enumerate() {
            let row = &temp[(ymin + y) * stride..(ymin + y + 1) * stride];
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += i32::from(v) * ky;
            }
        }
        for (d, &a) in out[yy * stride..(yy + 1) * stride].iter_mut().zip(&acc) {
            *d = clip8(a);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_stays_constant() {
        let data = vec![77u8; 64 * 48 * 3];
        let out = resize_bicubic(&data, (64, 48), 3, (30, 22));
        assert_eq!(out.len(), 30 * 22 * 3);
        assert!(out.iter().all(|&v| v == 77));
    }

    #[test]
    fn weights_sum_to_one_in_fixed_point() {
        for (i, o) in [(640, 298), (480, 224), (100, 224), (301, 299)] {
            let c = coefficients(i, o);
            for (xx, &(_, len)) in c.bounds.iter().enumerate() {
                let sum: i32 = c.weights[xx * c.ksize..xx * c.ksize + len].iter().sum();
                assert!(
                    (sum - (1 << PRECISION_BITS)).abs() <= len as i32,
                    "{i}->{o} at {xx}: {sum}"
                );
            }
        }
    }
}
