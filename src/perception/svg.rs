//! An SVG picture of a detection, for people looking at what the robot saw (nothing reads it
//! back): the whole camera picture, the depth image in grey levels behind it (near light, far
//! dark, no depth dark red) where the cloud is given, the chosen support plane's extent (dashed
//! blue) named among the planes found, each object group's outer loops, accepted holes (green,
//! labelled with their width) and refused candidates (orange, their reason in a tooltip),
//! reaching points (red dot: pole of inaccessibility, blue cross: cuboid centre) and normals
//! (5 cm arrows). Labels are kept inside the picture; a legend below it says what each mark is.

use std::fmt::Write;

use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::detect::Detection;

fn path(points: &[[u32; 2]]) -> String {
    let mut s = String::new();
    for (i, p) in points.iter().enumerate() {
        let _ = write!(s, "{}{} {} ", if i == 0 { 'M' } else { 'L' }, p[0], p[1]);
    }
    s.push('Z');
    s
}

fn project(k: &Intrinsics, p: [f64; 3]) -> Option<(f64, f64)> {
    (p[2] > 1e-6).then(|| (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy))
}

/// Standard base64 (RFC 4648, padded), for the embedded PNG.
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                out.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The depth of an organized cloud as an RGB PNG of its size: grey from light (the nearest
/// 2 %) to dark (the farthest 2 %), dark red where there is no depth. `None` for an
/// unorganized cloud or one of another size.
pub fn depth_png(cloud: &PointCloud, width: usize, height: usize) -> Option<Vec<u8>> {
    if cloud.height <= 1 || cloud.width != width || cloud.height != height {
        return None;
    }
    let mut zs: Vec<f32> = cloud
        .points
        .iter()
        .filter(|p| crate::perception::cloud::is_finite(p))
        .map(|p| p[2])
        .collect();
    if zs.is_empty() {
        return None;
    }
    let n = zs.len();
    let lo = *zs.select_nth_unstable_by(n / 50, f32::total_cmp).1;
    let hi = *zs.select_nth_unstable_by(n - 1 - n / 50, f32::total_cmp).1;
    let span = (hi - lo).max(1e-3);
    let mut rgb = Vec::with_capacity(width * height * 3);
    for p in &cloud.points {
        if crate::perception::cloud::is_finite(p) {
            let t = ((p[2] - lo) / span).clamp(0.0, 1.0);
            let g = (235.0 - 185.0 * t) as u8;
            rgb.extend([g, g, g]);
        } else {
            rgb.extend([70, 25, 25]);
        }
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().ok()?;
        w.write_image_data(&rgb).ok()?;
    }
    Some(out)
}

/// Writes `text` at (x, y) (its baseline's start), moved so that it stays inside a picture of
/// `w` x `h`, with a white halo so that it reads on any background.
fn label(
    s: &mut String,
    (x, y): (f64, f64),
    text: &str,
    size: f64,
    fill: &str,
    (w, h): (f64, f64),
) {
    // Sans-serif glyphs average about 0.58 of the font size.
    let width = 0.58 * size * text.chars().count() as f64;
    let x = x.min(w - width - 1.0).max(1.0);
    let y = y.min(h - 0.3 * size).max(size);
    let mut escaped = String::new();
    crate::xml::push_escaped(&mut escaped, text);
    let _ = writeln!(
        s,
        r##"<text x="{x:.1}" y="{y:.1}" font-size="{size:.1}" fill="{fill}" stroke="#ffffff" stroke-width="{:.2}" paint-order="stroke">{escaped}</text>"##,
        size * 0.22
    );
}

/// Draws the detection over the whole picture; `cloud` (the one detected on) gives the depth
/// background where it is organized.
pub fn render(det: &Detection, cloud: Option<&PointCloud>) -> String {
    let k = det.cloud.intrinsics.unwrap_or(Intrinsics::KINECT_V1);
    let (w, h) = (det.cloud.width.max(1), det.cloud.height.max(1));
    let (wf, hf) = (w as f64, h as f64);
    let font = (wf / 64.0).clamp(5.0, 14.0);
    let legend_h = 6.8 * font;
    let box_wh = (wf, hf);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {:.0}" width="{}" height="{:.0}" font-family="sans-serif">"##,
        hf + legend_h,
        w * 2,
        2.0 * (hf + legend_h)
    );
    let _ = writeln!(
        s,
        "<title>holeplan detection: {} hole(s), {} candidate(s) refused</title>",
        det.holes.len(),
        det.candidates.len()
    );
    let _ = writeln!(
        s,
        r##"<rect x="0" y="0" width="{w}" height="{:.0}" fill="#fafafa"/>"##,
        hf + legend_h
    );
    if let Some(png) = cloud.and_then(|c| depth_png(c, w, h)) {
        let _ = writeln!(
            s,
            r##"<image x="0" y="0" width="{w}" height="{h}" preserveAspectRatio="none" href="data:image/png;base64,{}"/>"##,
            base64(&png)
        );
    }
    // The support plane: its extent (the hull of its points, in its own frame) projected.
    let hull: Vec<(f64, f64)> = det
        .plane
        .extent_hull_in_plane
        .iter()
        .filter_map(|q| {
            let c = det.plane.camera_from_plane * crate::geometry::Point::new(q[0], q[1], 0.0);
            project(&k, [c.x, c.y, c.z])
        })
        .collect();
    if hull.len() >= 3 {
        let mut d = String::new();
        for (i, (u, v)) in hull.iter().enumerate() {
            let _ = write!(d, "{}{u:.1} {v:.1} ", if i == 0 { 'M' } else { 'L' });
        }
        d.push('Z');
        let _ = writeln!(
            s,
            r##"<path d="{d}" fill="#a8d0f0" fill-opacity="0.30" stroke="#3070b0" stroke-width="{:.2}" stroke-dasharray="4 2"/>"##,
            font * 0.15
        );
    }
    for cl in &det.loops {
        for o in &cl.outer {
            let _ = writeln!(
                s,
                r##"<path d="{}" fill="#c8c8d8" fill-opacity="0.45" stroke="#556" stroke-width="{:.2}"/>"##,
                path(o),
                font * 0.1
            );
        }
    }
    for c in &det.clusters {
        label(
            &mut s,
            (c.pixel_bbox.u0 as f64, c.pixel_bbox.v0 as f64 - 2.0),
            &format!("cluster {} ({} pts)", c.id, c.size),
            font * 0.8,
            "#334",
            box_wh,
        );
    }
    for cand in &det.candidates {
        let mut detail = String::new();
        crate::xml::push_escaped(&mut detail, &cand.detail);
        let _ = writeln!(
            s,
            r##"<path d="{}" fill="#f0a030" fill-opacity="0.35" stroke="#d07000" stroke-width="{:.2}"><title>{}: {}</title></path>"##,
            path(&cand.contour_px),
            font * 0.1,
            cand.reason.as_str(),
            detail
        );
    }
    for hole in &det.holes {
        let _ = writeln!(
            s,
            r##"<path d="{}" fill="#40c040" fill-opacity="0.40" stroke="#108010" stroke-width="{:.2}"><title>hole {}: width {:.1} mm, score {:.2}</title></path>"##,
            path(&hole.contour_px),
            font * 0.15,
            hole.id,
            hole.width_m * 1e3,
            hole.score
        );
        let g = &hole.camera;
        if let Some((pu, pv)) = project(&k, g.reaching_point_pole) {
            let tip = [
                g.reaching_point_pole[0] + 0.05 * g.normal[0],
                g.reaching_point_pole[1] + 0.05 * g.normal[1],
                g.reaching_point_pole[2] + 0.05 * g.normal[2],
            ];
            if let Some((tu, tv)) = project(&k, tip) {
                let _ = writeln!(
                    s,
                    r##"<line x1="{pu:.2}" y1="{pv:.2}" x2="{tu:.2}" y2="{tv:.2}" stroke="#e02020" stroke-width="{:.2}"/>"##,
                    font * 0.15
                );
            }
            let _ = writeln!(
                s,
                r##"<circle cx="{pu:.2}" cy="{pv:.2}" r="{:.2}" fill="#e02020"/>"##,
                font * 0.3
            );
            label(
                &mut s,
                (pu + font * 0.5, pv - font * 0.5),
                &format!("hole {} w={:.0} mm", hole.id, hole.width_m * 1e3),
                font,
                "#106010",
                box_wh,
            );
        }
        if let Some((cu, cv)) = project(&k, g.reaching_point_cuboid) {
            let r = font * 0.35;
            let _ = writeln!(
                s,
                r##"<path d="M{:.2} {:.2} L{:.2} {:.2} M{:.2} {:.2} L{:.2} {:.2}" stroke="#2040e0" stroke-width="{:.2}"/>"##,
                cu - r,
                cv - r,
                cu + r,
                cv + r,
                cu - r,
                cv + r,
                cu + r,
                cv - r,
                font * 0.12
            );
        }
    }
    legend(&mut s, det, font, hf, wf);
    s.push_str("</svg>\n");
    s
}

/// The strip under the picture: what each mark is, and which plane is the support.
fn legend(s: &mut String, det: &Detection, font: f64, top: f64, w: f64) {
    let f = font * 0.85;
    let row = |k: f64| top + f * (1.25 + 1.35 * k);
    let _ = writeln!(
        s,
        r##"<line x1="0" y1="{top:.1}" x2="{w:.1}" y2="{top:.1}" stroke="#999" stroke-width="0.5"/>"##
    );
    let chosen = det.planes.iter().position(|p| p.chosen);
    let plane = match chosen {
        Some(i) => format!(
            "support plane (dashed blue): plane {} of {} found, {:.2} m from the camera, {} inliers, {} sampled points resting on it",
            i + 1,
            det.planes.len(),
            det.plane.offset_m,
            det.plane.inliers,
            det.planes[i].resting_points
        ),
        None => format!(
            "support plane (dashed blue): {:.2} m from the camera, {} inliers",
            det.plane.offset_m, det.plane.inliers
        ),
    };
    label(s, (4.0, row(0.0)), &plane, f, "#3070b0", (w, row(0.0) + f));
    let swatches: [(&str, &str, String); 3] = [
        (
            "#40c040",
            "#108010",
            format!("hole found ({})", det.holes.len()),
        ),
        (
            "#f0a030",
            "#d07000",
            format!("loop refused ({}; reason on hover)", det.candidates.len()),
        ),
        ("#c8c8d8", "#556", "object outline".to_string()),
    ];
    let step = w / 3.0;
    for (i, (fill, stroke, text)) in swatches.iter().enumerate() {
        let x = 4.0 + step * i as f64;
        let y = row(1.0);
        let _ = writeln!(
            s,
            r##"<rect x="{x:.1}" y="{:.1}" width="{f:.1}" height="{:.1}" fill="{fill}" fill-opacity="0.6" stroke="{stroke}" stroke-width="0.5"/>"##,
            y - 0.8 * f,
            0.8 * f
        );
        label(
            s,
            (x + 1.4 * f, y),
            text,
            f * 0.9,
            "#222",
            (x + step, y + f),
        );
    }
    let y = row(2.0);
    for (i, grey) in ["#ebebeb", "#a0a0a0", "#323232", "#461919"]
        .iter()
        .enumerate()
    {
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{grey}"/>"##,
            4.0 + i as f64 * 0.9 * f,
            y - 0.8 * f,
            0.9 * f,
            0.8 * f
        );
    }
    label(
        s,
        (4.0 + 4.2 * f, y),
        "depth image: light near, dark far, dark red no depth",
        f * 0.9,
        "#222",
        (w, y + f),
    );
    let y = row(3.0);
    let _ = writeln!(
        s,
        r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#e02020"/>"##,
        4.0 + 0.4 * f,
        y - 0.3 * f,
        0.3 * f
    );
    label(
        s,
        (4.0 + 1.4 * f, y),
        "reaching point (pole of inaccessibility), red line: the hole's normal, 5 cm; blue cross: cuboid centre",
        f * 0.9,
        "#222",
        (w, y + f),
    );
}
