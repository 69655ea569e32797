//! Depth images: a 16-bit greyscale PNG in millimetres (0 = no depth) turned into an organized
//! cloud through pinhole intrinsics, and the same conversion for raw depth buffers (used by the
//! service for `DepthImage` messages).

use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::error::CloudError;

/// Back-projects a depth image in metres (0 or NaN = no depth) into an organized cloud.
///
/// # Errors
/// Bad intrinsics or a buffer whose length is not `width * height`.
pub fn depth_to_cloud(
    depth_m: &[f32],
    width: usize,
    height: usize,
    k: Intrinsics,
) -> Result<PointCloud, CloudError> {
    k.validate()?;
    if width.checked_mul(height) != Some(depth_m.len()) || width == 0 || height == 0 {
        return Err(CloudError::SizeMismatch {
            width,
            height,
            points: depth_m.len(),
        });
    }
    let mut points = Vec::with_capacity(depth_m.len());
    for v in 0..height {
        for u in 0..width {
            let z = depth_m[v * width + u];
            if z.is_finite() && z > 0.0 {
                let x = (u as f64 - k.cx) / k.fx * z as f64;
                let y = (v as f64 - k.cy) / k.fy * z as f64;
                points.push([x as f32, y as f32, z]);
            } else if z.is_infinite() {
                return Err(CloudError::InfiniteValue {
                    index: v * width + u,
                });
            } else {
                points.push([f32::NAN; 3]);
            }
        }
    }
    Ok(PointCloud {
        points,
        width,
        height,
        intrinsics: Some(k),
    })
}

/// Decodes a 16-bit greyscale PNG of millimetres into an organized cloud.
///
/// # Errors
/// Not a PNG, not 16-bit greyscale, over `max_points` pixels, or bad intrinsics.
pub fn parse_depth_png(
    bytes: &[u8],
    k: Intrinsics,
    max_points: usize,
) -> Result<PointCloud, CloudError> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder
        .read_info()
        .map_err(|e| CloudError::DepthPng(format!("not a readable PNG: {e}")))?;
    let info = reader.info();
    let (w, h) = (info.width as usize, info.height as usize);
    if w * h > max_points {
        return Err(CloudError::TooManyPoints {
            points: w * h,
            limit: max_points,
        });
    }
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        return Err(CloudError::DepthPng(format!(
            "expected 16-bit greyscale, got {:?} {:?}",
            info.bit_depth, info.color_type
        )));
    }
    let mut buf = vec![0u8; w * h * 2];
    reader
        .next_frame(&mut buf)
        .map_err(|e| CloudError::DepthPng(format!("cannot decode image data: {e}")))?;
    let depth: Vec<f32> = buf
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]) as f32 / 1000.0)
        .collect();
    depth_to_cloud(&depth, w, h, k)
}

/// Encodes millimetre depths as a 16-bit greyscale PNG.
///
/// # Errors
/// Only if the PNG encoder fails (sizes of zero).
pub fn write_depth_png(depth_mm: &[u16], width: u32, height: u32) -> Result<Vec<u8>, CloudError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc
            .write_header()
            .map_err(|e| CloudError::DepthPng(e.to_string()))?;
        let bytes: Vec<u8> = depth_mm.iter().flat_map(|d| d.to_be_bytes()).collect();
        w.write_image_data(&bytes)
            .map_err(|e| CloudError::DepthPng(e.to_string()))?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_roundtrip_back_projects_through_intrinsics() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 1.0,
            cy: 0.5,
        };
        let depth = [1000u16, 0, 2000, 500, 1500, 0];
        let png = write_depth_png(&depth, 3, 2).unwrap();
        let c = parse_depth_png(&png, k, 100).unwrap();
        assert_eq!((c.width, c.height), (3, 2));
        assert!(c.points[1][2].is_nan());
        let p = c.points[2];
        assert!(
            (p[2] - 2.0).abs() < 1e-6 && (p[0] - 0.02).abs() < 1e-6,
            "{p:?}"
        );
        assert!(parse_depth_png(b"not a png", k, 100).is_err());
        assert!(parse_depth_png(&png, k, 5).is_err());
        let bad = Intrinsics { fx: 0.0, ..k };
        assert!(matches!(
            parse_depth_png(&png, bad, 100),
            Err(CloudError::BadIntrinsics(_))
        ));
    }
}
