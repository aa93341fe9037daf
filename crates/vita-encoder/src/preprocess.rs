//! Image preprocessing as open_clip's ViT transform does it (docs/METHOD.md "The encoder"): resize the
//! shortest side to the model's image size (bicubic, antialiased, like PIL), center crop,
//! RGB in [0, 1], normalize with the encoder's mean/std.
//!
//! PIL details kept: images with alpha are resized premultiplied (PIL converts RGBA to RGBa
//! for resizing) and the alpha is then dropped; crop offsets round half to even (Python's
//! `round`). One deliberate difference: 16-bit images are reduced to 8 bits by their high byte
//! (what PIL does for 16-bit RGB) also for 16-bit grayscale, where PIL would clip to white.

use std::path::Path;

use image::imageops;
use image::{DynamicImage, GrayAlphaImage, GrayImage, ImageBuffer, Pixel, RgbImage, RgbaImage};

use crate::error::{Error, Result};
use crate::resample::resize_bicubic;

/// The most pixels (width × height) an image may have to be decoded, by default: 50 Mpixel,
/// far above any camera frame. A file's header is read first, so a "decompression bomb" (a
/// few KB whose header says 60000 × 60000) is refused before anything is allocated.
pub const DEFAULT_MAX_PIXELS: u64 = 50_000_000;

/// Decodes a JPEG or PNG file (any of 8/16-bit, gray, gray+alpha, RGB, RGBA) of at most
/// [`DEFAULT_MAX_PIXELS`]; see [`load_image_within`].
pub fn load_image(path: &Path) -> Result<DynamicImage> {
    load_image_within(path, DEFAULT_MAX_PIXELS)
}

/// Decodes a JPEG or PNG file whose header says it has at most `max_pixels` pixels.
///
/// JPEGs go through libjpeg-turbo's decoder (as PIL's do), so frames decode to the same pixels
/// as in open_clip's pipeline; a JPEG without its end marker is reported as truncated.
pub fn load_image_within(path: &Path, max_pixels: u64) -> Result<DynamicImage> {
    let data = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_image_within(&data, max_pixels).map_err(|reason| Error::Image {
        path: path.to_path_buf(),
        reason,
    })
}

/// Decodes the bytes of a JPEG or PNG image of at most [`DEFAULT_MAX_PIXELS`]; the error says
/// why it cannot.
pub fn decode_image(data: &[u8]) -> std::result::Result<DynamicImage, String> {
    decode_image_within(data, DEFAULT_MAX_PIXELS)
}

/// Width and height from an image's header, without decoding it.
pub fn image_dimensions(data: &[u8]) -> std::result::Result<(u32, u32), String> {
    if data.starts_with(&[0xFF, 0xD8]) {
        // libjpeg reports fatal errors by unwinding; keep them from crossing into the caller.
        let header = std::panic::catch_unwind(|| {
            mozjpeg::Decompress::new_mem(data).map(|d| (d.width() as u32, d.height() as u32))
        });
        return match header {
            Ok(Ok(dims)) => Ok(dims),
            Ok(Err(e)) => Err(format!("corrupt JPEG header: {e}")),
            Err(_) => Err("corrupt JPEG header (libjpeg gave up)".to_string()),
        };
    }
    image::ImageReader::new(std::io::Cursor::new(data))
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .into_dimensions()
        .map_err(|e| e.to_string())
}

/// The longest side a frame may have, in units of its shortest.
pub const MAX_ASPECT: u64 = 100;

/// The one size rule for every frame source (image files, encoded pictures, video frames,
/// dataset arrays, server uploads), applied to the size a header states **before** the pixels
/// are allocated: at most `max_pixels` pixels and an aspect ratio within [`MAX_ASPECT`]:1
/// (the short side is resized to the encoder's input, so a 1 × 16,000,000 strip would become
/// terabytes). The error says `W × H pixels, …` and what to do; callers say whose size it is.
pub fn check_frame_size(
    width: u64,
    height: u64,
    max_pixels: u64,
) -> std::result::Result<(), String> {
    let (short, long) = (width.min(height), width.max(height));
    if short == 0 {
        return Err(format!(
            "{width} × {height} pixels: a frame has no empty side"
        ));
    }
    if long > MAX_ASPECT.saturating_mul(short) {
        return Err(format!(
            "{width} × {height} pixels, an aspect ratio beyond {MAX_ASPECT}:1; resizing its \
             short side to the encoder's input would make it enormous"
        ));
    }
    let pixels = width.saturating_mul(height);
    if pixels > max_pixels {
        let mega = match max_pixels >= 100_000 {
            true => format!(" ({:.1} Mpixel)", max_pixels as f64 / 1e6),
            false => String::new(),
        };
        return Err(format!(
            "{width} × {height} = {pixels} pixels, more than the limit of {max_pixels}{mega}; a \
             frame that large is likely a decompression bomb (raise the limit with `max_pixels` \
             if it is real)"
        ));
    }
    Ok(())
}

/// Decodes the bytes of a JPEG or PNG image whose header says it has at most `max_pixels`
/// pixels and an aspect ratio within 100:1 ([`check_frame_size`]); the error says why it
/// cannot.
pub fn decode_image_within(
    data: &[u8],
    max_pixels: u64,
) -> std::result::Result<DynamicImage, String> {
    if data.is_empty() {
        return Err("the file is empty (0 bytes)".to_string());
    }
    let (w, h) = image_dimensions(data)?;
    check_frame_size(u64::from(w), u64::from(h), max_pixels)
        .map_err(|why| format!("its header says {why}"))?;
    if data.starts_with(&[0xFF, 0xD8]) {
        if let Some(image) = decode_jpeg(data)? {
            return Ok(image);
        }
    }
    image::load_from_memory(data).map_err(|e| e.to_string())
}

/// libjpeg-turbo decoding of gray and color JPEGs; `None` for color spaces it leaves to the
/// `image` crate (CMYK).
fn decode_jpeg(data: &[u8]) -> std::result::Result<Option<DynamicImage>, String> {
    // A complete JPEG ends with the EOI marker (maybe followed by a few padding bytes).
    let tail = &data[data.len().saturating_sub(64)..];
    if !tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
        return Err("truncated JPEG (no end-of-image marker)".to_string());
    }
    // libjpeg reports fatal errors by unwinding; keep them from crossing into the caller.
    let decoded = std::panic::catch_unwind(|| -> std::io::Result<Option<DynamicImage>> {
        let decompress = mozjpeg::Decompress::new_mem(data)?;
        let (w, h) = (decompress.width() as u32, decompress.height() as u32);
        match decompress.color_space() {
            mozjpeg::ColorSpace::JCS_GRAYSCALE => {
                let mut started = decompress.grayscale()?;
                let pixels: Vec<u8> = started.read_scanlines()?;
                started.finish()?;
                Ok(GrayImage::from_raw(w, h, pixels).map(DynamicImage::ImageLuma8))
            }
            mozjpeg::ColorSpace::JCS_CMYK | mozjpeg::ColorSpace::JCS_YCCK => Ok(None),
            _ => {
                let mut started = decompress.rgb()?;
                let pixels: Vec<[u8; 3]> = started.read_scanlines()?;
                started.finish()?;
                let flat: Vec<u8> = pixels.into_iter().flatten().collect();
                Ok(RgbImage::from_raw(w, h, flat).map(DynamicImage::ImageRgb8))
            }
        }
    });
    match decoded {
        Ok(Ok(Some(image))) => Ok(Some(image)),
        Ok(Ok(None)) if data.len() > 2 => Ok(None),
        Ok(Ok(None)) => Err("corrupt JPEG".to_string()),
        Ok(Err(e)) => Err(format!("corrupt JPEG: {e}")),
        Err(_) => Err("corrupt JPEG (libjpeg gave up)".to_string()),
    }
}

/// The 8-bit RGB image the model sees: resized so the shortest side is `size`, center-cropped
/// to `size × size` (before the [0, 1] scaling and normalization).
pub fn resize_crop(image: &DynamicImage, size: u32) -> RgbImage {
    let (w, h) = (image.width(), image.height());
    let (new_w, new_h) = shortest_side_to(w, h, size);
    let resized = match image {
        DynamicImage::ImageLuma8(gray) => gray_to_rgb(&resize(gray, new_w, new_h)),
        DynamicImage::ImageLuma16(_) => {
            let gray: GrayImage = map_channels(image.as_luma16().expect("luma16"), high_byte);
            gray_to_rgb(&resize(&gray, new_w, new_h))
        }
        DynamicImage::ImageLumaA8(_) | DynamicImage::ImageLumaA16(_) => {
            let la: GrayAlphaImage = match image {
                DynamicImage::ImageLumaA16(la16) => map_channels(la16, high_byte),
                _ => image.to_luma_alpha8(),
            };
            let resized = unpremultiply(&resize(&premultiply(&la), new_w, new_h));
            gray_to_rgb(&ImageBuffer::from_fn(new_w, new_h, |x, y| {
                image::Luma([resized.get_pixel(x, y)[0]])
            }))
        }
        DynamicImage::ImageRgb8(rgb) => resize(rgb, new_w, new_h),
        DynamicImage::ImageRgb16(rgb16) => {
            let rgb: RgbImage = map_channels(rgb16, high_byte);
            resize(&rgb, new_w, new_h)
        }
        _ => {
            // RGBA (8/16-bit) and float images: premultiplied resize, then drop alpha.
            let rgba: RgbaImage = match image {
                DynamicImage::ImageRgba16(rgba16) => map_channels(rgba16, high_byte),
                _ => image.to_rgba8(),
            };
            let resized = unpremultiply(&resize(&premultiply(&rgba), new_w, new_h));
            DynamicImage::ImageRgba8(resized).to_rgb8()
        }
    };
    center_crop(&resized, size)
}

/// The model input of one image: [`resize_crop`], scaled to [0, 1] and normalized.
///
/// # Shapes
/// → `3 · size · size` f32, channel-major (`[3, S, S]` flattened), ready for `Tensor::from_slice`.
pub fn preprocess(image: &DynamicImage, size: u32, mean: [f32; 3], std: [f32; 3]) -> Vec<f32> {
    to_chw(&resize_crop(image, size), mean, std)
}

/// An 8-bit RGB image as normalized channel-major floats: `(v / 255 - mean[c]) / std[c]`.
pub fn to_chw(rgb: &RgbImage, mean: [f32; 3], std: [f32; 3]) -> Vec<f32> {
    let plane = (rgb.width() * rgb.height()) as usize;
    let mut out = vec![0.0f32; 3 * plane];
    for (i, px) in rgb.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = (f32::from(px[c]) / 255.0 - mean[c]) / std[c];
        }
    }
    out
}

/// torchvision's `Resize(size)` on a PIL image: the short side becomes `size`, the long side
/// `int(size * long / short)`.
fn shortest_side_to(w: u32, h: u32, size: u32) -> (u32, u32) {
    let (short, long) = if w <= h { (w, h) } else { (h, w) };
    let new_long = (u64::from(size) * u64::from(long) / u64::from(short)) as u32;
    if w <= h {
        (size, new_long)
    } else {
        (new_long, size)
    }
}

/// torchvision's `CenterCrop(size)`: offsets `int(round((H - size) / 2))`, half to even.
fn center_crop(image: &RgbImage, size: u32) -> RgbImage {
    let offset = |len: u32| ((f64::from(len) - f64::from(size)) / 2.0).round_ties_even() as u32;
    imageops::crop_imm(
        image,
        offset(image.width()),
        offset(image.height()),
        size,
        size,
    )
    .to_image()
}

/// Bicubic resampling exactly as PIL ([`crate::resample`]). A no-op when the size is unchanged.
fn resize<P>(image: &ImageBuffer<P, Vec<u8>>, w: u32, h: u32) -> ImageBuffer<P, Vec<u8>>
where
    P: Pixel<Subpixel = u8>,
{
    if image.dimensions() == (w, h) {
        return image.clone();
    }
    let (iw, ih) = image.dimensions();
    let data = resize_bicubic(
        image.as_raw(),
        (iw as usize, ih as usize),
        usize::from(P::CHANNEL_COUNT),
        (w as usize, h as usize),
    );
    ImageBuffer::from_raw(w, h, data).expect("resize_bicubic returns w * h pixels")
}

fn high_byte(v: u16) -> u8 {
    (v >> 8) as u8
}

/// Converts a 16-bit buffer channel by channel.
fn map_channels<P, Q>(image: &ImageBuffer<P, Vec<u16>>, f: fn(u16) -> u8) -> ImageBuffer<Q, Vec<u8>>
where
    P: Pixel<Subpixel = u16>,
    Q: Pixel<Subpixel = u8>,
{
    let data: Vec<u8> = image.as_raw().iter().map(|&v| f(v)).collect();
    ImageBuffer::from_raw(image.width(), image.height(), data).expect("same layout")
}

/// PIL's `MULDIV255`: `round(a * b / 255)` in integers.
fn muldiv255(a: u8, b: u8) -> u8 {
    let t = u32::from(a) * u32::from(b) + 128;
    (((t >> 8) + t) >> 8) as u8
}

/// Premultiplies the color channels by alpha (the last channel), as PIL's RGBA -> RGBa.
fn premultiply<P: Pixel<Subpixel = u8>>(
    image: &ImageBuffer<P, Vec<u8>>,
) -> ImageBuffer<P, Vec<u8>> {
    let mut out = image.clone();
    for px in out.pixels_mut() {
        let ch = px.channels_mut();
        let alpha = ch[ch.len() - 1];
        let n = ch.len() - 1;
        for v in &mut ch[..n] {
            *v = muldiv255(*v, alpha);
        }
    }
    out
}

/// Undoes [`premultiply`] as PIL's RGBa -> RGBA: `min(255, 255 * v / alpha)`, integer division.
fn unpremultiply<P: Pixel<Subpixel = u8>>(
    image: &ImageBuffer<P, Vec<u8>>,
) -> ImageBuffer<P, Vec<u8>> {
    let mut out = image.clone();
    for px in out.pixels_mut() {
        let ch = px.channels_mut();
        let alpha = u32::from(ch[ch.len() - 1]);
        if alpha == 0 || alpha == 255 {
            continue;
        }
        let n = ch.len() - 1;
        for v in &mut ch[..n] {
            *v = (255 * u32::from(*v) / alpha).min(255) as u8;
        }
    }
    out
}

fn gray_to_rgb(gray: &GrayImage) -> RgbImage {
    DynamicImage::ImageLuma8(gray.clone()).to_rgb8()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_follow_torchvision() {
        assert_eq!(shortest_side_to(640, 480, 224), (298, 224));
        assert_eq!(shortest_side_to(480, 640, 224), (224, 298));
        assert_eq!(shortest_side_to(100, 100, 224), (224, 224));
    }

    #[test]
    fn crop_rounds_half_to_even() {
        // (299 - 224) / 2 = 37.5 -> 38; (297 - 224) / 2 = 36.5 -> 36.
        let img = RgbImage::from_fn(299, 224, |x, _| image::Rgb([x as u8, 0, 0]));
        assert_eq!(center_crop(&img, 224).get_pixel(0, 0)[0], 38);
        let img = RgbImage::from_fn(297, 224, |x, _| image::Rgb([x as u8, 0, 0]));
        assert_eq!(center_crop(&img, 224).get_pixel(0, 0)[0], 36);
    }

    #[test]
    fn output_is_square_and_normalized() {
        let img =
            DynamicImage::ImageRgb8(RgbImage::from_pixel(640, 480, image::Rgb([255, 0, 128])));
        let v = preprocess(&img, 224, [0.5; 3], [0.5; 3]);
        assert_eq!(v.len(), 3 * 224 * 224);
        assert_eq!(v[0], 1.0); // (1 - 0.5) / 0.5
        assert_eq!(v[224 * 224], -1.0);
    }

    #[test]
    fn premultiply_round_trip_is_pil_like() {
        assert_eq!(muldiv255(255, 128), 128);
        assert_eq!(muldiv255(100, 0), 0);
        let img = RgbaImage::from_pixel(1, 1, image::Rgba([200, 100, 50, 128]));
        let back = unpremultiply(&premultiply(&img));
        assert_eq!(back.get_pixel(0, 0).0, [199, 99, 49, 128]);
    }
}
