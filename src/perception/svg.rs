//! An SVG picture of a detection in image (pixel) coordinates: the support plane's extent
//! (dashed blue, with its distance and inliers), each cluster's outer loops,
//! accepted holes (green) and rejected candidates (orange, with their reason), reaching points
//! (red dot: pole of inaccessibility, blue cross: cuboid centre) and normals (5 cm arrows).
//! For people looking at what the robot saw; nothing reads it back.

use std::fmt::Write;

use crate::perception::cloud::Intrinsics;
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

/// Draws the detection. The view is cropped to the clusters that have loops.
pub fn render(det: &Detection) -> String {
    let k = det.cloud.intrinsics.unwrap_or(Intrinsics::KINECT_V1);
    let (mut u0, mut v0, mut u1, mut v1) = (u32::MAX, u32::MAX, 0u32, 0u32);
    for c in &det.clusters {
        u0 = u0.min(c.pixel_bbox[0] as u32);
        v0 = v0.min(c.pixel_bbox[1] as u32);
        u1 = u1.max(c.pixel_bbox[2] as u32);
        v1 = v1.max(c.pixel_bbox[3] as u32);
    }
    if u0 > u1 {
        (u0, v0, u1, v1) = (0, 0, det.cloud.width as u32, det.cloud.height as u32);
    }
    let m = 10;
    let (x, y) = (u0.saturating_sub(m), v0.saturating_sub(m));
    let (w, h) = (u1 - u0 + 2 * m, v1 - v0 + 2 * m);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="{x} {y} {w} {h}" width="{}" height="{}" font-family="sans-serif">"##,
        w * 3,
        h * 3
    );
    let _ = writeln!(
        s,
        r##"<rect x="{x}" y="{y}" width="{w}" height="{h}" fill="#fafafa"/>"##
    );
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
            r##"<path d="{d}" fill="#a8d0f0" fill-opacity="0.35" stroke="#3070b0" stroke-width="0.5" stroke-dasharray="2 1"/>"##
        );
        let _ = writeln!(
            s,
            r##"<text x="{}" y="{}" font-size="6" fill="#3070b0">support plane: {:.2} m from the camera, {} inliers</text>"##,
            x + 2,
            y + 8,
            det.plane.offset_m,
            det.plane.inliers
        );
    }
    for cl in &det.loops {
        for o in &cl.outer {
            {
                let _ = writeln!(
                    s,
                    r##"<path d="{}" fill="#c8c8d8" fill-opacity="0.6" stroke="#556" stroke-width="0.4"/>"##,
                    path(o)
                );
            }
        }
    }
    for c in &det.clusters {
        let _ = writeln!(
            s,
            r##"<text x="{}" y="{}" font-size="6" fill="#334">cluster {} ({} pts)</text>"##,
            c.pixel_bbox[0],
            c.pixel_bbox[1].saturating_sub(2),
            c.id,
            c.size
        );
    }
    for cand in &det.candidates {
        let mut detail = String::new();
        crate::xml::push_escaped(&mut detail, &cand.detail);
        let _ = writeln!(
            s,
            r##"<path d="{}" fill="#f0a030" fill-opacity="0.3" stroke="#d07000" stroke-width="0.4"><title>{}: {}</title></path>"##,
            path(&cand.contour_px),
            cand.reason.as_str(),
            detail
        );
    }
    for hole in &det.holes {
        let _ = writeln!(
            s,
            r##"<path d="{}" fill="#40c040" fill-opacity="0.35" stroke="#108010" stroke-width="0.6"><title>hole {}: width {:.1} mm, score {:.2}</title></path>"##,
            path(&hole.contour_px),
            hole.id,
            hole.width_m * 1e3,
            hole.score
        );
        let g = &hole.camera;
        if let Some((pu, pv)) = project(&k, g.reaching_point_pole) {
            let _ = writeln!(
                s,
                r##"<circle cx="{pu:.2}" cy="{pv:.2}" r="1.2" fill="#e02020"/>"##
            );
            let tip = [
                g.reaching_point_pole[0] + 0.05 * g.normal[0],
                g.reaching_point_pole[1] + 0.05 * g.normal[1],
                g.reaching_point_pole[2] + 0.05 * g.normal[2],
            ];
            if let Some((tu, tv)) = project(&k, tip) {
                let _ = writeln!(
                    s,
                    r##"<line x1="{pu:.2}" y1="{pv:.2}" x2="{tu:.2}" y2="{tv:.2}" stroke="#e02020" stroke-width="0.6"/>"##
                );
            }
            let _ = writeln!(
                s,
                r##"<text x="{:.1}" y="{:.1}" font-size="5" fill="#106010">hole {} w={:.0}mm</text>"##,
                pu + 2.0,
                pv - 2.0,
                hole.id,
                hole.width_m * 1e3
            );
        }
        if let Some((cu, cv)) = project(&k, g.reaching_point_cuboid) {
            let _ = writeln!(
                s,
                r##"<path d="M{:.2} {:.2} L{:.2} {:.2} M{:.2} {:.2} L{:.2} {:.2}" stroke="#2040e0" stroke-width="0.5"/>"##,
                cu - 1.5,
                cv - 1.5,
                cu + 1.5,
                cv + 1.5,
                cu - 1.5,
                cv + 1.5,
                cu + 1.5,
                cv - 1.5
            );
        }
    }
    s.push_str("</svg>\n");
    s
}
