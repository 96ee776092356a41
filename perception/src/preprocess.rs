//! Camera preprocessing exactly as the official NEAT agent's `scale_and_crop_image`
//! with scale 1: a centre crop of `crop_px` x `crop_px`, channels first, pixel
//! values 0..255 as `f32` (no normalisation; the encoder graph normalises).
//!
//! Crop origin: `row0 = h/2 - crop/2`, `col0 = w/2 - crop/2` in integer division,
//! so a 400x300 image gives rows 22..278 and columns 72..328.
//!
//! Pixel formats: only 8-bit RGB is accepted. The official agent converts the
//! CARLA BGRA frame to RGB before the crop and the network was trained on RGB
//! PNGs; an RGBA or grey image is refused with an error naming the file rather
//! than silently dropping alpha or replicating grey, because either would hide a
//! wrongly configured camera. JPEG files are decoded with the `image` crate's
//! decoder, which can differ from libjpeg (PIL) by one grey level in places; PNG
//! decoding is exact.
//!
//! Sizes: an image's header is read first and its dimensions checked against
//! [`MAX_IMAGE_SIDE_PX`] and [`MAX_IMAGE_PIXELS`] before any pixel buffer is
//! allocated; the decoder's own buffers are bounded by [`MAX_DECODER_ALLOC_BYTES`].
//! A header claiming a huge image is an error naming the file, never an
//! allocation failure.

use crate::error::PerceptionError;
use image::{ColorType, ImageDecoder, ImageReader, Limits, RgbImage};
use std::path::Path;

/// Largest image side decoded, pixels (camera frames are 400x300 in the
/// official data; 8K video is 7680 wide).
pub const MAX_IMAGE_SIDE_PX: u32 = 8192;
/// Largest pixel count decoded (width x height): 8K UHD, 7680 x 4320.
pub const MAX_IMAGE_PIXELS: u64 = 7680 * 4320;
/// Bound on the decoder's own allocations, bytes.
pub const MAX_DECODER_ALLOC_BYTES: u64 = 256 << 20;

/// Checks header dimensions against [`MAX_IMAGE_SIDE_PX`] and [`MAX_IMAGE_PIXELS`].
pub fn check_image_size(name: &str, width_px: u32, height_px: u32) -> Result<(), PerceptionError> {
    let pixels = u64::from(width_px) * u64::from(height_px);
    if width_px > MAX_IMAGE_SIDE_PX || height_px > MAX_IMAGE_SIDE_PX || pixels > MAX_IMAGE_PIXELS {
        return Err(PerceptionError::TooLarge {
            name: name.to_string(),
            width_px,
            height_px,
            max_side_px: MAX_IMAGE_SIDE_PX,
            max_pixels: MAX_IMAGE_PIXELS,
        });
    }
    Ok(())
}

fn decode_error(path: &Path, e: image::ImageError) -> PerceptionError {
    match e {
        image::ImageError::IoError(source) => PerceptionError::ImageIo {
            path: path.display().to_string(),
            source,
        },
        other => PerceptionError::ImageDecode {
            path: path.display().to_string(),
            message: other.to_string(),
        },
    }
}

/// Decodes an 8-bit RGB PNG or JPEG into `out`, reusing its pixel storage when
/// the size is unchanged (the usual case for a fixed camera). The header's
/// dimensions are checked ([`check_image_size`]) before anything is allocated.
pub fn load_rgb_into(path: &Path, out: &mut RgbImage) -> Result<(), PerceptionError> {
    let mut reader = ImageReader::open(path)
        .map_err(|source| PerceptionError::ImageIo {
            path: path.display().to_string(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| PerceptionError::ImageIo {
            path: path.display().to_string(),
            source,
        })?;
    // The dimensions are checked below with their values in the error; the
    // limits bound what the decoder allocates while reading the header and rows.
    let mut limits = Limits::default();
    limits.max_image_width = None;
    limits.max_image_height = None;
    limits.max_alloc = Some(MAX_DECODER_ALLOC_BYTES);
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(|e| decode_error(path, e))?;
    let (w, h) = decoder.dimensions();
    check_image_size(&path.display().to_string(), w, h)?;
    let color = decoder.color_type();
    if color != ColorType::Rgb8 {
        return Err(PerceptionError::PixelFormat {
            name: path.display().to_string(),
            found: format!("{color:?}"),
        });
    }
    if out.width() != w || out.height() != h {
        *out = RgbImage::new(w, h);
    }
    let buf: &mut [u8] = out;
    decoder.read_image(buf).map_err(|e| decode_error(path, e))
}

/// Decodes an 8-bit RGB PNG or JPEG into a new image.
pub fn load_rgb(path: &Path) -> Result<RgbImage, PerceptionError> {
    let mut img = RgbImage::new(0, 0);
    load_rgb_into(path, &mut img)?;
    Ok(img)
}

/// Checks that `img` can be centre-cropped to `crop_px`; `name` goes into the error.
pub fn check_crop(img: &RgbImage, crop_px: u32, name: &str) -> Result<(), PerceptionError> {
    if img.width() < crop_px || img.height() < crop_px {
        return Err(PerceptionError::TooSmall {
            name: name.to_string(),
            width_px: img.width(),
            height_px: img.height(),
            crop_px,
        });
    }
    Ok(())
}

/// Top-left corner `(row0, col0)` of the official centre crop of a `w` x `h` image.
pub fn crop_origin(width_px: u32, height_px: u32, crop_px: u32) -> (u32, u32) {
    (height_px / 2 - crop_px / 2, width_px / 2 - crop_px / 2)
}

/// Writes the centre crop of `img` into `out` as `[3][crop][crop]` float 0..255.
/// `out` must hold exactly `3 * crop_px * crop_px` values. Allocation-free.
pub fn crop_into(
    img: &RgbImage,
    crop_px: u32,
    name: &str,
    out: &mut [f32],
) -> Result<(), PerceptionError> {
    check_crop(img, crop_px, name)?;
    let c = crop_px as usize;
    let plane = c * c;
    if out.len() != 3 * plane {
        return Err(PerceptionError::run(
            "preprocess",
            format!(
                "crop buffer holds {} values, a {crop_px}x{crop_px} crop needs {}",
                out.len(),
                3 * plane
            ),
        ));
    }
    let (row0, col0) = crop_origin(img.width(), img.height(), crop_px);
    let stride = img.width() as usize * 3;
    let raw: &[u8] = img.as_raw();
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for y in 0..c {
        let start = (row0 as usize + y) * stride + col0 as usize * 3;
        let src = &raw[start..start + 3 * c];
        let row = y * c;
        for (x, px) in src.chunks_exact(3).enumerate() {
            r[row + x] = px[0] as f32;
            g[row + x] = px[1] as f32;
            b[row + x] = px[2] as f32;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x % 256) as u8, (y % 256) as u8, ((x + 2 * y) % 251) as u8])
        })
    }

    /// The pattern image of `w` x `h` and its 256 px centre crop.
    fn pattern_and_crop(w: u32, h: u32) -> (RgbImage, Vec<f32>) {
        let img = pattern(w, h);
        let mut out = vec![0.0; 3 * 256 * 256];
        crop_into(&img, 256, "test", &mut out).unwrap();
        (img, out)
    }

    #[test]
    fn official_crop_of_400x300() {
        assert_eq!(crop_origin(400, 300, 256), (22, 72));
        let (img, out) = pattern_and_crop(400, 300);
        // channel-first: out[c][y][x] = img[22 + y][72 + x][c]
        for &(y, x) in &[(0usize, 0usize), (0, 255), (255, 0), (255, 255), (100, 37)] {
            let p = img.get_pixel(72 + x as u32, 22 + y as u32);
            for c in 0..3 {
                assert_eq!(out[c * 65536 + y * 256 + x], p[c] as f32);
            }
        }
        assert_eq!(out[0], 72.0);
        assert_eq!(out[65536], 22.0);
    }

    #[test]
    fn odd_sizes_use_integer_division() {
        // 301 x 257: rows 128-128 = 0 .. 256, cols 150-128 = 22 .. 278
        assert_eq!(crop_origin(301, 257, 256), (0, 22));
        let (_, out) = pattern_and_crop(301, 257);
        assert_eq!(out[0], 22.0);
    }

    #[test]
    fn too_small_is_named() {
        let img = pattern(300, 255);
        let mut out = vec![0.0; 3 * 256 * 256];
        let e = crop_into(&img, 256, "left.png", &mut out).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("left.png") && s.contains("300x255"), "{s}");
    }

    /// A PNG whose header claims `w` x `h` RGB pixels, with one tiny IDAT.
    pub(crate) fn huge_png_header(w: u32, h: u32) -> Vec<u8> {
        fn crc32(bytes: &[u8]) -> u32 {
            let mut c = 0xffff_ffffu32;
            for &b in bytes {
                c ^= u32::from(b);
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xedb8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let start = out.len();
            out.extend(kind);
            out.extend(data);
            let crc = crc32(&out[start..]);
            out.extend(crc.to_be_bytes());
        }
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend(w.to_be_bytes());
        ihdr.extend(h.to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]); // 8-bit RGB, deflate, no filter, no interlace
        chunk(&mut png, b"IHDR", &ihdr);
        chunk(
            &mut png,
            b"IDAT",
            &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
        );
        chunk(&mut png, b"IEND", &[]);
        png
    }

    #[test]
    fn files_round_trip_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let img = pattern(64, 48);
        let p = dir.path().join("ok.png");
        img.save(&p).unwrap();
        assert_eq!(load_rgb(&p).unwrap(), img);

        let rgba = image::RgbaImage::new(8, 8);
        let p = dir.path().join("rgba.png");
        rgba.save(&p).unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("rgba.png") && e.contains("Rgba8"), "{e}");

        let grey = image::GrayImage::new(8, 8);
        let p = dir.path().join("grey.png");
        grey.save(&p).unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("grey.png") && e.contains("L8"), "{e}");

        let p = dir.path().join("corrupt.png");
        let bytes = std::fs::read(dir.path().join("ok.png")).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("corrupt.png"), "{e}");

        let p = dir.path().join("missing.png");
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");

        // A header claiming 100000 x 100000 px is refused before allocating.
        let p = dir.path().join("huge.png");
        std::fs::write(&p, huge_png_header(100_000, 100_000)).unwrap();
        let e = load_rgb(&p).unwrap_err();
        assert!(matches!(e, PerceptionError::TooLarge { .. }), "{e}");
        let s = e.to_string();
        assert!(s.contains("huge.png") && s.contains("100000x100000"), "{s}");
        // Within each side bound but above the pixel bound.
        std::fs::write(&p, huge_png_header(8192, 8192)).unwrap();
        let e = load_rgb(&p).unwrap_err();
        assert!(matches!(e, PerceptionError::TooLarge { .. }), "{e}");

        let p = dir.path().join("ok.jpg");
        img.save(&p).unwrap();
        let back = load_rgb(&p).unwrap();
        assert_eq!(back.dimensions(), (64, 48));
    }
}
