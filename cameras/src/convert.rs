//! Pixel conversion (RGB24, YUYV, MJPEG to RGB) and the fit of any sensor
//! size to the network's 400x300 camera input.
//!
//! Another aspect ratio is scaled to *cover* 400x300 and centre-cropped: the
//! image is scaled by `max(400 / w, 300 / h)` (bilinear, pixel centres
//! aligned), so the shorter relative side fills the target and the longer
//! one loses equal margins on both sides. Nothing is stretched: a 16:9 sensor
//! keeps its full height and loses its left and right edges, a 1:1 sensor its
//! top and bottom. The network's own 256x256 centre crop then follows.

use crate::config::PixelFormat;
use image::RgbImage;

/// Width of the official NEAT camera image, px.
pub const NET_WIDTH_PX: u32 = 400;
/// Height of the official NEAT camera image, px.
pub const NET_HEIGHT_PX: u32 = 300;
/// Largest MJPEG frame decoded, bytes of decoder memory.
pub const MAX_DECODE_BYTES: u64 = 256 << 20;

/// Why a buffer could not be converted.
#[derive(Debug, Clone, PartialEq)]
pub enum ConvertError {
    /// The buffer does not hold the negotiated frame (size or stride).
    Size(String),
    /// The JPEG decoder refused the buffer.
    Decode(String),
}

/// Bytes an uncompressed frame of this format occupies with `stride` bytes
/// per line (`None` for MJPEG, whose size varies).
pub fn frame_bytes(format: PixelFormat, stride: u32, height_px: u32) -> Option<usize> {
    match format {
        PixelFormat::Rgb24 | PixelFormat::Yuyv => Some(stride as usize * height_px as usize),
        PixelFormat::Mjpeg => None,
    }
}

/// Converts one buffer into `out` (already `width_px` x `height_px`).
/// `stride` is the bytes per line the driver reported (0: packed).
pub fn to_rgb(
    format: PixelFormat,
    data: &[u8],
    stride: u32,
    out: &mut RgbImage,
) -> Result<(), ConvertError> {
    let (w, h) = (out.width() as usize, out.height() as usize);
    let bpp = match format {
        PixelFormat::Rgb24 => 3,
        PixelFormat::Yuyv => 2,
        PixelFormat::Mjpeg => return decode_jpeg(data, out),
    };
    let stride = if stride == 0 {
        w * bpp
    } else {
        stride as usize
    };
    if stride < w * bpp || data.len() < stride * (h - 1) + w * bpp {
        return Err(ConvertError::Size(format!(
            "{} bytes, a {w}x{h} {} frame with {stride} bytes per line needs {}",
            data.len(),
            format.name(),
            stride * h
        )));
    }
    let dst: &mut [u8] = out;
    for y in 0..h {
        let src = &data[y * stride..y * stride + w * bpp];
        let row = &mut dst[y * w * 3..(y + 1) * w * 3];
        match format {
            PixelFormat::Rgb24 => row.copy_from_slice(src),
            _ => yuyv_row(src, row),
        }
    }
    Ok(())
}

/// BT.601 limited-range YCbCr to RGB, integer arithmetic (the coefficients
/// scaled by 256, rounded), clamped to 0..=255.
pub fn ycbcr_to_rgb(y: u8, cb: u8, cr: u8) -> [u8; 3] {
    let c = (y as i32 - 16) * 298;
    let d = cb as i32 - 128;
    let e = cr as i32 - 128;
    let px = |v: i32| ((v + 128) >> 8).clamp(0, 255) as u8;
    [px(c + 409 * e), px(c - 100 * d - 208 * e), px(c + 516 * d)]
}

fn yuyv_row(src: &[u8], row: &mut [u8]) {
    let w = row.len() / 3;
    for x in 0..w {
        let pair = &src[(x / 2) * 4..(x / 2) * 4 + 4];
        let y = if x % 2 == 0 { pair[0] } else { pair[2] };
        row[x * 3..x * 3 + 3].copy_from_slice(&ycbcr_to_rgb(y, pair[1], pair[3]));
    }
}

fn decode_jpeg(data: &[u8], out: &mut RgbImage) -> Result<(), ConvertError> {
    use image::ImageDecoder;
    let mut dec = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(data))
        .map_err(|e| ConvertError::Decode(e.to_string()))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    limits.max_image_width = Some(crate::config::MAX_SIDE_PX);
    limits.max_image_height = Some(crate::config::MAX_SIDE_PX);
    dec.set_limits(limits)
        .map_err(|e| ConvertError::Decode(e.to_string()))?;
    let (w, h) = dec.dimensions();
    if (w, h) != out.dimensions() {
        return Err(ConvertError::Size(format!(
            "JPEG of {w}x{h} px, the negotiated size is {}x{}",
            out.width(),
            out.height()
        )));
    }
    if dec.color_type() != image::ColorType::Rgb8 {
        // Grey or CMYK JPEGs: decode through the generic path, then convert.
        let img = image::DynamicImage::from_decoder(dec)
            .map_err(|e| ConvertError::Decode(e.to_string()))?;
        out.copy_from_slice(img.to_rgb8().as_raw());
        return Ok(());
    }
    dec.read_image(out)
        .map_err(|e| ConvertError::Decode(e.to_string()))
}

/// The source rectangle `(x0, y0, w, h)` in sensor pixels (fractional) that
/// scale-to-cover maps onto a `dst_w` x `dst_h` image.
pub fn cover_rect(src_w: u32, src_h: u32, dst_w: u32, dst_h: u32) -> (f64, f64, f64, f64) {
    let s = (dst_w as f64 / src_w as f64).max(dst_h as f64 / src_h as f64);
    let (w, h) = (dst_w as f64 / s, dst_h as f64 / s);
    ((src_w as f64 - w) / 2.0, (src_h as f64 - h) / 2.0, w, h)
}

/// Scales `src` to cover `dst` and centre-crops it (bilinear); a source of
/// the destination's size is copied. Allocation-free.
pub fn fit_cover(src: &RgbImage, dst: &mut RgbImage) {
    if src.dimensions() == dst.dimensions() {
        dst.copy_from_slice(src);
        return;
    }
    let (sw, sh) = (src.width() as usize, src.height() as usize);
    let (dw, dh) = (dst.width(), dst.height());
    let (x0, y0, w, h) = cover_rect(src.width(), src.height(), dw, dh);
    let (kx, ky) = (w / dw as f64, h / dh as f64);
    let s: &[u8] = src;
    let d: &mut [u8] = dst;
    // Sample position of a destination pixel centre, clamped to the edge pixels.
    let pos = |i: u32, k: f64, o: f64, n: usize| -> (usize, usize, f64) {
        let p = (o + (i as f64 + 0.5) * k - 0.5).clamp(0.0, (n - 1) as f64);
        let a = p.floor() as usize;
        (a, (a + 1).min(n - 1), p - a as f64)
    };
    for y in 0..dh {
        let (ya, yb, fy) = pos(y, ky, y0, sh);
        for x in 0..dw {
            let (xa, xb, fx) = pos(x, kx, x0, sw);
            let o = (y as usize * dw as usize + x as usize) * 3;
            for c in 0..3 {
                let at = |yy: usize, xx: usize| s[(yy * sw + xx) * 3 + c] as f64;
                let top = at(ya, xa) * (1.0 - fx) + at(ya, xb) * fx;
                let bot = at(yb, xa) * (1.0 - fx) + at(yb, xb) * fx;
                d[o + c] = (top * (1.0 - fy) + bot * fy).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb_of(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y)))
    }

    #[test]
    fn rgb24_honours_the_stride_and_refuses_a_short_buffer() {
        let mut data = vec![0u8; 8 * 2];
        data[..6].copy_from_slice(&[1, 2, 3, 4, 5, 6]);
        data[8..14].copy_from_slice(&[7, 8, 9, 10, 11, 12]);
        let mut out = RgbImage::new(2, 2);
        to_rgb(PixelFormat::Rgb24, &data, 8, &mut out).unwrap();
        assert_eq!(out.as_raw(), &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        let e = to_rgb(PixelFormat::Rgb24, &data[..10], 8, &mut out).unwrap_err();
        assert!(
            matches!(e, ConvertError::Size(ref m) if m.contains("10 bytes")),
            "{e:?}"
        );
    }

    #[test]
    fn yuyv_limited_range_reaches_black_white_and_primaries() {
        assert_eq!(ycbcr_to_rgb(16, 128, 128), [0, 0, 0]);
        assert_eq!(ycbcr_to_rgb(235, 128, 128), [255, 255, 255]);
        // BT.601 red: Y 81, Cb 90, Cr 240.
        let r = ycbcr_to_rgb(81, 90, 240);
        assert!(r[0] >= 254 && r[1] <= 1 && r[2] <= 1, "{r:?}");
        // Two pixels share the chroma pair: Y0 U Y1 V.
        let mut out = RgbImage::new(2, 1);
        to_rgb(PixelFormat::Yuyv, &[16, 128, 235, 128], 0, &mut out).unwrap();
        assert_eq!(out.as_raw(), &[0, 0, 0, 255, 255, 255]);
    }

    #[test]
    fn mjpeg_decodes_to_the_negotiated_size_only() {
        let img = rgb_of(
            32,
            16,
            |x, _| if x < 16 { [250, 10, 10] } else { [10, 10, 250] },
        );
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&img)
            .unwrap();
        let mut out = RgbImage::new(32, 16);
        to_rgb(PixelFormat::Mjpeg, &jpeg, 0, &mut out).unwrap();
        let p = out.get_pixel(4, 8).0;
        assert!(p[0] > 200 && p[2] < 60, "{p:?}");
        let q = out.get_pixel(28, 8).0;
        assert!(q[2] > 200 && q[0] < 60, "{q:?}");
        let mut wrong = RgbImage::new(64, 16);
        let e = to_rgb(PixelFormat::Mjpeg, &jpeg, 0, &mut wrong).unwrap_err();
        assert!(matches!(e, ConvertError::Size(_)), "{e:?}");
        let e = to_rgb(PixelFormat::Mjpeg, &[0xff, 0xd8, 1, 2], 0, &mut out).unwrap_err();
        assert!(matches!(e, ConvertError::Decode(_)), "{e:?}");
    }

    #[test]
    fn official_size_is_copied_and_twice_the_size_is_halved() {
        let src = rgb_of(400, 300, |x, y| [(x % 251) as u8, (y % 253) as u8, 7]);
        let mut dst = RgbImage::new(NET_WIDTH_PX, NET_HEIGHT_PX);
        fit_cover(&src, &mut dst);
        assert_eq!(dst, src);
        // 800x600 of 2x2 blocks: each destination pixel is one block.
        let big = rgb_of(800, 600, |x, y| {
            [(x / 2 % 256) as u8, (y / 2 % 256) as u8, 0]
        });
        fit_cover(&big, &mut dst);
        assert_eq!(dst.get_pixel(123, 45).0, [123, 45, 0]);
    }

    #[test]
    fn a_wider_sensor_keeps_its_height_and_loses_its_sides() {
        // 16:9, 1600x900 -> scale 1/3 -> 533.3x300, the middle 400 columns kept.
        let (x0, y0, w, h) = cover_rect(1600, 900, 400, 300);
        assert!((x0 - 200.0).abs() < 1e-9 && y0 == 0.0 && (w - 1200.0).abs() < 1e-9 && h == 900.0);
        // Columns coloured by which third of the sensor they are in: the
        // outer sixths (x < 200, x >= 1400) must be gone, the middle kept.
        let src = rgb_of(1600, 900, |x, y| {
            let band = if x < 200 {
                0
            } else if x >= 1400 {
                255
            } else {
                128
            };
            [band, (y * 255 / 899) as u8, 0]
        });
        let mut dst = RgbImage::new(400, 300);
        fit_cover(&src, &mut dst);
        for y in [0, 150, 299] {
            assert_eq!(dst.get_pixel(0, y).0[0], 128);
            assert_eq!(dst.get_pixel(399, y).0[0], 128);
        }
        // The full height is kept: top row from the sensor's top, bottom from its bottom.
        assert!(dst.get_pixel(200, 0).0[1] <= 2 && dst.get_pixel(200, 299).0[1] >= 253);
    }

    #[test]
    fn a_taller_sensor_keeps_its_width_and_loses_top_and_bottom() {
        let (x0, y0, w, h) = cover_rect(600, 600, 400, 300);
        assert!(x0 == 0.0 && (y0 - 75.0).abs() < 1e-9 && w == 600.0 && (h - 450.0).abs() < 1e-9);
        let src = rgb_of(600, 600, |x, y| {
            [
                (x * 255 / 599) as u8,
                if (75..525).contains(&y) { 128 } else { 0 },
                0,
            ]
        });
        let mut dst = RgbImage::new(400, 300);
        fit_cover(&src, &mut dst);
        assert_eq!(dst.get_pixel(10, 0).0[1], 128);
        assert_eq!(dst.get_pixel(10, 299).0[1], 128);
        assert!(dst.get_pixel(0, 150).0[0] <= 1 && dst.get_pixel(399, 150).0[0] >= 254);
    }
}
