//! An SVG picture of a plan, for a person checking what the robot will do (nothing reads it
//! back): four views in the robot's base frame, the whole workspace from above and from the
//! side and the same two close to the hole. The cloud (grey dots), the planned hole's contour
//! (red) and its axis, the tool point's path through the trajectory (green), the arm's joints
//! at its key poses (start, before the insertion, inserted, lifted; blue, darker later). A
//! failure draws the holes that were tried and writes the failure with its numbers (what
//! collided with what) under the views.

use std::fmt::Write;

use crate::geometry::{Iso3, Real};
use crate::perception::cloud::PointCloud;
use crate::perception::detect::Detection;
use crate::planning::plan::{Plan, PlanFailure, PlanOutcome, Planner};
use crate::robot::fk::Kinematics;

/// One view: which base-frame axes go right and up, and the window it shows (metres).
struct View {
    title: String,
    /// Base-frame coordinate index and sign for the page's right and up.
    right: (usize, Real),
    up: (usize, Real),
    centre: [Real; 2],
    half_m: Real,
    /// Page origin of the panel and its size in px.
    at: (Real, Real),
    size: Real,
}

impl View {
    fn map(&self, p: &[Real; 3]) -> Option<(Real, Real)> {
        let r = p[self.right.0] * self.right.1 - self.centre[0];
        let u = p[self.up.0] * self.up.1 - self.centre[1];
        if r.abs() > self.half_m || u.abs() > self.half_m {
            return None;
        }
        let k = self.size / (2.0 * self.half_m);
        Some((
            self.at.0 + (r + self.half_m) * k,
            self.at.1 + (self.half_m - u) * k,
        ))
    }

    fn polyline(&self, s: &mut String, pts: &[[Real; 3]], stroke: &str, width: Real, extra: &str) {
        let mut d = String::new();
        let mut pen = false;
        for p in pts {
            match self.map(p) {
                Some((x, y)) => {
                    let _ = write!(d, "{}{x:.1} {y:.1} ", if pen { 'L' } else { 'M' });
                    pen = true;
                }
                None => pen = false,
            }
        }
        if !d.is_empty() {
            let _ = writeln!(
                s,
                r##"<path d="{d}" fill="none" stroke="{stroke}" stroke-width="{width}" {extra}/>"##
            );
        }
    }
}

fn text(s: &mut String, x: Real, y: Real, size: Real, fill: &str, t: &str) {
    let mut e = String::new();
    crate::xml::push_escaped(&mut e, t);
    let _ = writeln!(
        s,
        r##"<text x="{x:.1}" y="{y:.1}" font-size="{size}" fill="{fill}">{e}</text>"##
    );
}

/// What a plan picture shows: the plan, or the failure and the holes it was about.
pub enum Planned<'a> {
    Plan(&'a Plan),
    Failure(&'a PlanFailure),
}

impl<'a> From<&'a Result<PlanOutcome, PlanFailure>> for Planned<'a> {
    fn from(r: &'a Result<PlanOutcome, PlanFailure>) -> Self {
        match r {
            Ok(o) => Planned::Plan(&o.plan),
            Err(e) => Planned::Failure(e),
        }
    }
}

/// The arm's joint positions (base frame) at `q`, with the tool point last.
fn arm_points(kin: &Kinematics, tool: &Iso3, q: &[Real]) -> Vec<[Real; 3]> {
    let mut out: Vec<[Real; 3]> = vec![[0.0, 0.0, 0.0]];
    if let Ok(links) = kin.link_poses(q) {
        for l in &links {
            let t = l.translation.vector;
            out.push([t.x, t.y, t.z]);
        }
        if let Some(last) = links.last() {
            let t = (last * tool).translation.vector;
            out.push([t.x, t.y, t.z]);
        }
    }
    out
}

/// Panel size and the gap around panels (SVG pixels).
const PANEL: Real = 360.0;
const GAP: Real = 16.0;

/// The key poses' colours, start to lift.
const SHADES: [&str; 5] = ["#9ab8e8", "#6890d0", "#3868b8", "#183c80", "#0a2050"];

/// Draws the plan (or the failure) over the scene it was planned in: four views (the workspace
/// from above and from the side, the same close to the hole), the legend, and the notes.
pub fn render(
    planner: &Planner,
    cloud: &PointCloud,
    base_from_camera: &Iso3,
    det: &Detection,
    planned: Planned<'_>,
) -> String {
    let focus_hole = match &planned {
        Planned::Plan(p) => det.holes.iter().find(|h| h.id == p.hole.id),
        Planned::Failure(_) => det.holes.first(),
    };
    let focus: [Real; 3] = match (&planned, focus_hole.and_then(|h| h.base.as_ref())) {
        (Planned::Plan(p), _) => p.hole.reaching_point_base,
        (_, Some(g)) => g.reaching_point_pole,
        _ => [0.7, 0.0, -0.1],
    };
    let views = views(focus);
    let width = 3.0 * GAP + 2.0 * PANEL;
    let notes_top = 3.0 * 28.0 + 2.0 * PANEL;
    let scene = ScenePoints::of(cloud, base_from_camera, focus);
    let drawn = Drawn::of(planner, &planned);
    let notes = &drawn.notes;
    let mut s = String::new();
    let height = notes_top + 16.0 * (notes.len() as Real + 1.0) + 8.0;
    let _ = writeln!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height:.0}" width="{width}" height="{height:.0}" font-family="sans-serif">"##
    );
    let _ = writeln!(s, "<title>holeplan plan</title>");
    let _ = writeln!(
        s,
        r##"<rect x="0" y="0" width="{width}" height="{height:.0}" fill="#ffffff"/>"##
    );
    for (vi, v) in views.iter().enumerate() {
        draw_view(&mut s, v, vi >= 2, &scene, det, focus_hole, &drawn);
    }
    legend(&mut s, notes_top, &drawn);
    for (i, (line, colour)) in notes.iter().enumerate() {
        // Long failure messages are cut to the picture's width.
        let max_chars = ((width - 2.0 * GAP) / 5.6) as usize;
        let shown: String = if line.chars().count() > max_chars {
            line.chars()
                .take(max_chars - 1)
                .chain(std::iter::once('…'))
                .collect()
        } else {
            line.clone()
        };
        text(
            &mut s,
            GAP,
            notes_top + 8.0 + 16.0 * (i as Real + 0.5),
            10.0,
            colour,
            &shown,
        );
    }
    s.push_str("</svg>\n");
    s
}

/// The four views: the workspace from above and from the robot's right, and the same within
/// 12 cm of `focus`.
fn views(focus: [Real; 3]) -> [View; 4] {
    [
        View {
            title: "from above (x forward, up the page; y to the left)".into(),
            right: (1, -1.0),
            up: (0, 1.0),
            centre: [0.0, 0.55],
            half_m: 0.75,
            at: (GAP, 28.0),
            size: PANEL,
        },
        View {
            title: "from the robot's right (x forward, to the right; z up)".into(),
            right: (0, 1.0),
            up: (2, 1.0),
            centre: [0.55, 0.1],
            half_m: 0.75,
            at: (2.0 * GAP + PANEL, 28.0),
            size: PANEL,
        },
        View {
            title: "near the hole, from above (+-12 cm)".into(),
            right: (1, -1.0),
            up: (0, 1.0),
            centre: [-focus[1], focus[0]],
            half_m: 0.12,
            at: (GAP, 2.0 * 28.0 + PANEL),
            size: PANEL,
        },
        View {
            title: "near the hole, from the robot's right (+-12 cm)".into(),
            right: (0, 1.0),
            up: (2, 1.0),
            centre: [focus[0], focus[2]],
            half_m: 0.12,
            at: (2.0 * GAP + PANEL, 2.0 * 28.0 + PANEL),
            size: PANEL,
        },
    ]
}

/// The cloud in the base frame (thinned to at most 3000 points over all and 3000 near the
/// hole when drawn), and which of its points lie within 12 cm of the focus.
struct ScenePoints {
    base_pts: Vec<[Real; 3]>,
    near: Vec<usize>,
    thin_all: usize,
    thin_near: usize,
}

impl ScenePoints {
    fn of(cloud: &PointCloud, base_from_camera: &Iso3, focus: [Real; 3]) -> Self {
        let base_pts: Vec<[Real; 3]> = cloud
            .points
            .iter()
            .filter(|p| crate::perception::cloud::is_finite(p))
            .map(|p| {
                let q = base_from_camera * crate::geometry::p3(*p);
                [q.x, q.y, q.z]
            })
            .collect();
        let near: Vec<usize> = (0..base_pts.len())
            .filter(|&k| (0..3).all(|i| (base_pts[k][i] - focus[i]).abs() <= 0.12))
            .collect();
        let thin_all = (base_pts.len() / 3000).max(1);
        let thin_near = (near.len() / 3000).max(1);
        ScenePoints {
            base_pts,
            near,
            thin_all,
            thin_near,
        }
    }
}

/// What is drawn of the plan: the arm at its key poses, the tool path, and the notes (text,
/// colour) under the views.
struct Drawn {
    poses: Vec<(String, Vec<[Real; 3]>)>,
    tool_path: Vec<[Real; 3]>,
    notes: Vec<(String, &'static str)>,
}

impl Drawn {
    fn of(planner: &Planner, planned: &Planned<'_>) -> Self {
        let mut notes: Vec<(String, &'static str)> = Vec::new();
        let mut poses: Vec<(String, Vec<[Real; 3]>)> = Vec::new();
        let mut tool_path: Vec<[Real; 3]> = Vec::new();
        if let Planned::Plan(plan) = &planned
            && let Some((kin, tool)) = super::arm_and_tool(planner, plan)
        {
            let pts = &plan.trajectory.points;
            tool_path = super::tool_path(planner, plan, 8)
                .iter()
                .map(|p| [p.x, p.y, p.z])
                .collect();
            if let Some(first) = pts.first() {
                poses.push(("start".into(), arm_points(&kin, &tool, &first.positions)));
            }
            for seg in &plan.segments {
                if let Some(p) = pts.get(seg.last_point) {
                    poses.push((
                        format!("end of {}", seg.name),
                        arm_points(&kin, &tool, &p.positions),
                    ));
                }
            }
            notes.push((
                format!(
                    "{} arm, hole {} ({:.0} mm wide): entering {:.0} deg from its axis, {:.1} s; checker {}",
                    plan.arm,
                    plan.hole.id,
                    plan.hole.width_m * 1e3,
                    plan.hole.tilt_deg,
                    plan.duration_s,
                    if plan.check.passed { "passed" } else { "FAILED" }
                ),
                "#106010",
            ));
        }
        if let Planned::Failure(f) = &planned {
            notes.push((format!("no plan: {:?}: {}", f.code, f.message), "#b01010"));
            for a in f.attempts.iter().take(6) {
                notes.push((
                    format!("hole {} {} arm: {}", a.hole_id, a.arm, a.message),
                    "#602020",
                ));
            }
        }
        Drawn {
            poses,
            tool_path,
            notes,
        }
    }
}

/// One view: its frame, title and scale bar, the cloud, every hole's contour and axis, the arm
/// at its key poses and the tool path.
fn draw_view(
    s: &mut String,
    v: &View,
    close: bool,
    scene: &ScenePoints,
    det: &Detection,
    focus_hole: Option<&crate::perception::holes::Hole>,
    drawn: &Drawn,
) {
    let (poses, tool_path) = (&drawn.poses, &drawn.tool_path);
    let _ = writeln!(
        s,
        r##"<rect x="{:.1}" y="{:.1}" width="{}" height="{}" fill="#f6f6f6" stroke="#bbb"/>"##,
        v.at.0, v.at.1, v.size, v.size
    );
    text(s, v.at.0, v.at.1 - 6.0, 11.0, "#222", &v.title);
    let k = v.size / (2.0 * v.half_m);
    let bar = if v.half_m > 0.5 { 0.2 } else { 0.05 };
    let _ = writeln!(
        s,
        r##"<path d="M{:.1} {:.1} h{:.1}" stroke="#333" stroke-width="2"/>"##,
        v.at.0 + 8.0,
        v.at.1 + v.size - 8.0,
        bar * k
    );
    text(
        s,
        v.at.0 + 12.0 + bar * k,
        v.at.1 + v.size - 4.0,
        10.0,
        "#333",
        &format!("{:.0} cm", bar * 100.0),
    );
    let mut dots = String::new();
    let mut draw = |p: &[Real; 3]| {
        if let Some((x, y)) = v.map(p) {
            let _ = write!(dots, "M{x:.1} {y:.1}h0.01");
        }
    };
    if close {
        scene
            .near
            .iter()
            .step_by(scene.thin_near)
            .for_each(|&k| draw(&scene.base_pts[k]));
    } else {
        scene.base_pts.iter().step_by(scene.thin_all).for_each(draw);
    }
    let _ = writeln!(
        s,
        r##"<path d="{dots}" stroke="#a0a0a0" stroke-width="{}" stroke-linecap="round"/>"##,
        if close { 2.2 } else { 1.6 }
    );
    for h in &det.holes {
        let Some(g) = &h.base else { continue };
        let mut c = g.contour.clone();
        if let Some(f) = c.first().copied() {
            c.push(f);
        }
        let planned_hole = focus_hole.is_some_and(|f| f.id == h.id);
        let colour = if planned_hole { "#e02020" } else { "#e08080" };
        v.polyline(s, &c, colour, 1.5, "");
        let n = g.normal;
        let p = g.reaching_point_pole;
        let axis = [
            [p[0] - 0.05 * n[0], p[1] - 0.05 * n[1], p[2] - 0.05 * n[2]],
            [p[0] + 0.05 * n[0], p[1] + 0.05 * n[1], p[2] + 0.05 * n[2]],
        ];
        v.polyline(s, &axis, colour, 0.8, r#"stroke-dasharray="3 2""#);
    }
    for (i, (_, pts)) in poses.iter().enumerate() {
        let shade = SHADES[i.min(SHADES.len() - 1)];
        v.polyline(
            s,
            pts,
            shade,
            2.0,
            r#"stroke-linejoin="round" stroke-opacity="0.85""#,
        );
    }
    v.polyline(s, tool_path, "#10a010", 1.6, "");
}

/// The key poses' legend, the tool path's and the hole contour's, above the notes.
fn legend(s: &mut String, notes_top: Real, drawn: &Drawn) {
    let (poses, tool_path) = (&drawn.poses, &drawn.tool_path);
    let mut x = GAP;
    let y = notes_top - 12.0;
    for (i, (name, _)) in poses.iter().enumerate() {
        let shade = SHADES[i.min(SHADES.len() - 1)];
        let _ = writeln!(
            s,
            r##"<path d="M{x:.1} {:.1} h14" stroke="{shade}" stroke-width="3"/>"##,
            y - 4.0
        );
        text(s, x + 18.0, y, 10.0, "#222", &format!("arm: {name}"));
        x += 26.0 + 6.0 * name.len() as Real + 24.0;
    }
    if !tool_path.is_empty() {
        let _ = writeln!(
            s,
            r##"<path d="M{x:.1} {:.1} h14" stroke="#10a010" stroke-width="2"/>"##,
            y - 4.0
        );
        text(s, x + 18.0, y, 10.0, "#222", "tool point's path");
        x += 120.0;
    }
    let _ = writeln!(
        s,
        r##"<path d="M{x:.1} {:.1} h14" stroke="#e02020" stroke-width="2"/>"##,
        y - 4.0
    );
    text(s, x + 18.0, y, 10.0, "#222", "hole contour, dashed: axis");
}
