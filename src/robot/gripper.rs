//! The electric gripper of an arm, from the URDF's collision shapes: the two finger links
//! (children of prismatic joints under `{arm}_gripper_base`) and their tips, the passable
//! cross-section perpendicular to the fingers for a given opening, and the insertion tool frame.
//!
//! The tool frame (the paper's finger point "as close to the palm as possible for the entire
//! body of the finger to pass through the hole") lies on the centre line of the closed pair, or
//! of the inserted finger when the gripper is open, `distance_from_root_m` (default 25 mm) from
//! the finger root, z along the fingers towards the tips. Everything beyond it passes the hole;
//! knuckles and palm stay clear.

use serde::Serialize;

use crate::geometry::{Iso3, Real};
use crate::robot::error::RobotError;
use crate::robot::model::{Joint, JointKind, RobotModel, Shape};

/// Default distance of the tool point from the finger root, metres.
pub const DEFAULT_TOOL_DISTANCE_M: Real = 0.025;

/// Which part goes through the hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Inserted {
    /// Closed: both fingers together, as one hook.
    Pair,
    /// Open: the first finger (the `*_l_finger`); the other must clear the object.
    OneFinger,
}

/// The cross-section of what passes the hole, in the gripper-base x-y plane (metres).
#[derive(Debug, Clone, Serialize)]
pub struct CrossSection {
    pub arm: String,
    pub opening_m: Real,
    pub inserted: Inserted,
    /// Bounding rectangle [x0, x1, y0, y1] of the inserted shapes beyond the tool point.
    pub bounds_m: [Real; 4],
    /// Shorter and longer side of that rectangle, and its diagonal.
    pub width_m: Real,
    pub length_m: Real,
    pub diagonal_m: Real,
    /// Clear gap between the two fingers (0 when closed).
    pub finger_gap_m: Real,
}

struct Finger {
    joint: usize,
    /// Shapes of the finger and its tip in the finger frame: (pose, shape).
    shapes: Vec<(Iso3, Shape)>,
}

/// A finger's tips: the fixed joints to its link's children.
fn tip_joints(model: &RobotModel, finger_link: usize) -> impl Iterator<Item = &Joint> {
    model
        .joints
        .iter()
        .filter(move |t| t.parent == finger_link && t.kind == JointKind::Fixed)
}

fn fingers(model: &RobotModel, arm: &str) -> Result<(usize, Vec<Finger>), RobotError> {
    let base_name = format!("{arm}_gripper_base");
    let base = model
        .link(&base_name)
        .ok_or(RobotError::MissingLink(base_name))?;
    let mut out = Vec::new();
    for (ji, j) in model.joints.iter().enumerate() {
        if j.parent != base || j.kind != JointKind::Prismatic {
            continue;
        }
        let mut shapes: Vec<(Iso3, Shape)> = model.links[j.child]
            .collisions
            .iter()
            .map(|c| (c.link_from_shape, c.shape.clone()))
            .collect();
        for t in tip_joints(model, j.child) {
            for c in &model.links[t.child].collisions {
                shapes.push((t.parent_from_joint * c.link_from_shape, c.shape.clone()));
            }
        }
        out.push(Finger { joint: ji, shapes });
    }
    if out.len() != 2 {
        return Err(RobotError::BadJoint {
            joint: format!("{arm}_gripper_base"),
            message: format!("expected two prismatic finger joints, found {}", out.len()),
        });
    }
    out.sort_by(|a, b| model.joints[a.joint].name.cmp(&model.joints[b.joint].name));
    Ok((base, out))
}

/// Axis-aligned x-y rectangle and z range of a shape posed in the gripper-base frame.
fn footprint(p: &Iso3, s: &Shape) -> Option<([Real; 4], [Real; 2])> {
    let (hx, hy, hz) = match s {
        Shape::Box { size_m } => (size_m[0] / 2.0, size_m[1] / 2.0, size_m[2] / 2.0),
        Shape::Cylinder { radius_m, length_m } => (*radius_m, *radius_m, length_m / 2.0),
        Shape::Sphere { radius_m } => (*radius_m, *radius_m, *radius_m),
        Shape::Mesh { .. } => return None,
    };
    let r = p.rotation.to_rotation_matrix();
    let m = r.matrix();
    let ext = |row: usize| m[(row, 0)].abs() * hx + m[(row, 1)].abs() * hy + m[(row, 2)].abs() * hz;
    let c = p.translation.vector;
    Some((
        [c.x - ext(0), c.x + ext(0), c.y - ext(1), c.y + ext(1)],
        [c.z - ext(2), c.z + ext(2)],
    ))
}

/// A finger joint's value for an opening: it moves outwards by `opening_m` (its range is
/// [0, max] or [-max, 0]), clamped to the range.
fn travel(j: &crate::robot::model::Joint, opening_m: Real) -> Real {
    if j.limits.upper > 0.0 {
        opening_m.min(j.limits.upper)
    } else {
        (-opening_m).max(j.limits.lower)
    }
}

/// Finger poses in the gripper-base frame for an opening (each finger's travel, metres).
fn finger_frames(model: &RobotModel, fs: &[Finger], opening_m: Real) -> Vec<Iso3> {
    fs.iter()
        .map(|f| {
            let j = &model.joints[f.joint];
            let v = travel(j, opening_m);
            j.parent_from_joint * Iso3::translation(j.axis[0] * v, j.axis[1] * v, j.axis[2] * v)
        })
        .collect()
}

/// `gripper_base_from_tool` for the opening.
///
/// # Errors
/// No gripper on that arm.
pub fn tool_in_gripper_base(
    model: &RobotModel,
    arm: &str,
    opening_m: Real,
    distance_from_root_m: Real,
) -> Result<Iso3, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    let frames = finger_frames(model, &fs, opening_m);
    let root_z = frames[0].translation.z.min(frames[1].translation.z);
    let centre_y = |k: usize| -> Real {
        // Centre line of finger k: the middle of its main (longest) box.
        let (p, s) = fs[k]
            .shapes
            .iter()
            .max_by(|a, b| {
                let len = |s: &Shape| {
                    if let Shape::Box { size_m } = s {
                        size_m[2]
                    } else {
                        0.0
                    }
                };
                len(&a.1).total_cmp(&len(&b.1))
            })
            .expect("a finger has shapes");
        footprint(&(frames[k] * p), s)
            .map(|(r, _)| 0.5 * (r[2] + r[3]))
            .unwrap_or(frames[k].translation.y)
    };
    let y = if opening_m <= 1e-9 {
        0.5 * (centre_y(0) + centre_y(1))
    } else {
        centre_y(0)
    };
    Ok(Iso3::translation(0.0, y, root_z + distance_from_root_m))
}

/// `{arm}_gripper_from_tool`: the tool frame relative to the IK tip link.
///
/// # Errors
/// No gripper or no `{arm}_gripper` link.
pub fn tool_in_tip(
    model: &RobotModel,
    arm: &str,
    opening_m: Real,
    distance_from_root_m: Real,
) -> Result<Iso3, RobotError> {
    let base_from_tool = tool_in_gripper_base(model, arm, opening_m, distance_from_root_m)?;
    let tip = format!("{arm}_gripper");
    let chain = model.chain(&format!("{arm}_gripper_base"), &tip)?;
    let mut base_from_tip = Iso3::identity();
    for &j in &chain.joints {
        base_from_tip *= model.joints[j].parent_from_joint;
    }
    Ok(base_from_tip.inverse() * base_from_tool)
}

/// `{arm}_gripper_from_gripper_base`: the gripper base relative to the IK tip link.
///
/// # Errors
/// No `{arm}_gripper_base` to `{arm}_gripper` chain.
pub fn gripper_base_in_tip(model: &RobotModel, arm: &str) -> Result<Iso3, RobotError> {
    let tip = format!("{arm}_gripper");
    let chain = model.chain(&format!("{arm}_gripper_base"), &tip)?;
    let mut base_from_tip = Iso3::identity();
    for &j in &chain.joints {
        base_from_tip *= model.joints[j].parent_from_joint;
    }
    Ok(base_from_tip.inverse())
}

/// The finger joints (model joint index, value) that give the opening: each finger's travel,
/// clamped to its range.
///
/// # Errors
/// No gripper on that arm.
pub fn finger_joint_values(
    model: &RobotModel,
    arm: &str,
    opening_m: Real,
) -> Result<Vec<(usize, Real)>, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    Ok(fs
        .iter()
        .map(|f| (f.joint, travel(&model.joints[f.joint], opening_m)))
        .collect())
}

/// The largest opening (each finger's full travel), metres.
///
/// # Errors
/// No gripper on that arm.
pub fn max_opening_m(model: &RobotModel, arm: &str) -> Result<Real, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    Ok(fs
        .iter()
        .map(|f| {
            let l = model.joints[f.joint].limits;
            l.upper.abs().max(l.lower.abs())
        })
        .fold(Real::MAX, Real::min))
}

/// Finger length from the root (where the fingers leave the gripper base) to the farthest tip,
/// metres, along the fingers.
///
/// # Errors
/// No gripper on that arm.
pub fn finger_length_m(model: &RobotModel, arm: &str) -> Result<Real, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    let frames = finger_frames(model, &fs, 0.0);
    let root_z = frames[0].translation.z.min(frames[1].translation.z);
    let mut tip_z = root_z;
    for (k, f) in fs.iter().enumerate() {
        for (p, s) in &f.shapes {
            if let Some((_, z)) = footprint(&(frames[k] * p), s) {
                tip_z = tip_z.max(z[1]);
            }
        }
    }
    Ok(tip_z - root_z)
}

/// The fingers' inner faces and the loop that fingers and palm make, for caging: in the
/// gripper-base frame, for an opening.
#[derive(Debug, Clone, Serialize)]
pub struct FingerPair {
    /// Each finger's centre line: (x, y) of its main box and its root and tip heights (z),
    /// the inserted (`*_l_finger`) first.
    pub centre_xy_m: [[Real; 2]; 2],
    pub root_z_m: Real,
    pub tip_z_m: Real,
    /// The y of each finger's face towards the other (the closing direction is y).
    pub inner_face_y_m: [Real; 2],
    /// The x range both fingers cover.
    pub x_range_m: [Real; 2],
}

impl FingerPair {
    /// The clear gap between the inner faces, metres.
    pub fn gap_m(&self) -> Real {
        (self.inner_face_y_m[1] - self.inner_face_y_m[0]).abs()
    }

    /// The closed curve of fingers and palm: the first finger's centre line from root to tip,
    /// across to the second's tip (the one part of the loop that is not material: the escape
    /// gap), down the second finger, and back across the palm.
    pub fn loop_points(&self) -> [[Real; 3]; 4] {
        let [a, b] = self.centre_xy_m;
        [
            [a[0], a[1], self.root_z_m],
            [a[0], a[1], self.tip_z_m],
            [b[0], b[1], self.tip_z_m],
            [b[0], b[1], self.root_z_m],
        ]
    }
}

/// Each finger's x-y rectangle over its shapes that reach beyond `tool_z` (the parts that go
/// through a hole; the knuckles between the tool point and the palm stay out), and the tips'
/// height, in the gripper-base frame.
fn rects_beyond(fs: &[Finger], frames: &[Iso3], tool_z: Real) -> (Vec<[Real; 4]>, Real) {
    let mut tip_z = Real::MIN;
    let mut rects = Vec::new();
    for (k, f) in fs.iter().enumerate() {
        let mut r = [Real::MAX, Real::MIN, Real::MAX, Real::MIN];
        for (p, s) in &f.shapes {
            let Some((fr, z)) = footprint(&(frames[k] * p), s) else {
                continue;
            };
            tip_z = tip_z.max(z[1]);
            if z[1] > tool_z {
                r = [
                    r[0].min(fr[0]),
                    r[1].max(fr[1]),
                    r[2].min(fr[2]),
                    r[3].max(fr[3]),
                ];
            }
        }
        rects.push(r);
    }
    (rects, tip_z)
}

/// The finger pair at an opening (see [`FingerPair`]).
///
/// # Errors
/// No gripper on that arm.
pub fn finger_pair(
    model: &RobotModel,
    arm: &str,
    opening_m: Real,
) -> Result<FingerPair, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    let frames = finger_frames(model, &fs, opening_m);
    let root_z = frames[0].translation.z.min(frames[1].translation.z);
    // The fingers' faces are those of their shapes beyond the tool point (the knuckles
    // between it and the palm reach towards each other, as `cross_section` leaves them out).
    let tool_z = root_z + DEFAULT_TOOL_DISTANCE_M;
    let (rects, tip_z) = rects_beyond(&fs, &frames, tool_z);
    let centre = |r: &[Real; 4]| [0.5 * (r[0] + r[1]), 0.5 * (r[2] + r[3])];
    let (a, b) = (rects[0], rects[1]);
    // The faces that look at each other along y.
    let inner = if centre(&a)[1] < centre(&b)[1] {
        [a[3], b[2]]
    } else {
        [a[2], b[3]]
    };
    Ok(FingerPair {
        centre_xy_m: [centre(&a), centre(&b)],
        root_z_m: root_z,
        tip_z_m: tip_z,
        inner_face_y_m: inner,
        x_range_m: [a[0].max(b[0]), a[1].min(b[1])],
    })
}

/// The links that go through the hole (each finger and its tips): both fingers' for the
/// closed pair, the first finger's for one open finger.
///
/// # Errors
/// No gripper on that arm.
pub fn inserted_links(
    model: &RobotModel,
    arm: &str,
    inserted: Inserted,
) -> Result<Vec<usize>, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    let count = match inserted {
        Inserted::Pair => 2,
        Inserted::OneFinger => 1,
    };
    let mut out = Vec::new();
    for f in fs.iter().take(count) {
        let link = model.joints[f.joint].child;
        out.push(link);
        out.extend(tip_joints(model, link).map(|t| t.child));
    }
    Ok(out)
}

/// The passable cross-section for an opening: closed, both fingers; open, one finger.
///
/// # Errors
/// No gripper on that arm.
pub fn cross_section(
    model: &RobotModel,
    arm: &str,
    opening_m: Real,
) -> Result<CrossSection, RobotError> {
    let (_, fs) = fingers(model, arm)?;
    let frames = finger_frames(model, &fs, opening_m);
    let tool_z = tool_in_gripper_base(model, arm, opening_m, DEFAULT_TOOL_DISTANCE_M)?
        .translation
        .z;
    let inserted = if opening_m <= 1e-9 {
        Inserted::Pair
    } else {
        Inserted::OneFinger
    };
    let (per_finger, _) = rects_beyond(&fs, &frames, tool_z);
    let mut b = [Real::MAX, Real::MIN, Real::MAX, Real::MIN];
    for (k, fb) in per_finger.iter().enumerate() {
        if inserted == Inserted::Pair || k == 0 {
            b = [
                b[0].min(fb[0]),
                b[1].max(fb[1]),
                b[2].min(fb[2]),
                b[3].max(fb[3]),
            ];
        }
    }
    let (wx, wy) = (b[1] - b[0], b[3] - b[2]);
    let gap =
        (per_finger[0][2].max(per_finger[1][2]) - per_finger[0][3].min(per_finger[1][3])).max(0.0);
    Ok(CrossSection {
        arm: arm.to_string(),
        opening_m,
        inserted,
        bounds_m: b,
        width_m: wx.min(wy),
        length_m: wx.max(wy),
        diagonal_m: wx.hypot(wy),
        finger_gap_m: gap,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::baxter;

    #[test]
    fn the_inserted_links_are_the_first_finger_alone_or_both() {
        let m = baxter().unwrap();
        let names = |inserted| -> Vec<String> {
            let mut v: Vec<String> = inserted_links(&m, "right", inserted)
                .unwrap()
                .into_iter()
                .map(|l| m.links[l].name.clone())
                .collect();
            v.sort();
            v
        };
        assert_eq!(
            names(Inserted::OneFinger),
            ["r_gripper_l_finger", "r_gripper_l_finger_tip"]
        );
        assert_eq!(
            names(Inserted::Pair),
            [
                "r_gripper_l_finger",
                "r_gripper_l_finger_tip",
                "r_gripper_r_finger",
                "r_gripper_r_finger_tip"
            ]
        );
    }

    #[test]
    fn baxter_finger_cross_sections_differ_per_arm() {
        let m = baxter().unwrap();
        let left = cross_section(&m, "left", 0.0).unwrap();
        let right = cross_section(&m, "right", 0.0).unwrap();
        // Paddle tips are 42 mm across; half-round tips 16 mm.
        assert!(
            (left.length_m - 0.042).abs() < 1e-6 || left.length_m > 0.042,
            "{left:?}"
        );
        assert!(right.width_m >= 0.016 - 1e-9, "{right:?}");
        assert!(left.length_m > right.width_m);
        // Open: one finger only, and a gap between the fingers.
        let open = cross_section(&m, "right", 0.02).unwrap();
        assert_eq!(open.inserted, Inserted::OneFinger);
        assert!(open.finger_gap_m > right.finger_gap_m);
        // The tool point is 25 mm from the finger root, on the pair's centre line.
        let t = tool_in_gripper_base(&m, "left", 0.0, 0.025).unwrap();
        assert!(
            t.translation.y.abs() < 1e-9 && (t.translation.z - 0.045).abs() < 1e-9,
            "{t}"
        );
        let tt = tool_in_tip(&m, "left", 0.0, 0.025).unwrap();
        assert!((tt.translation.z - (0.045 - 0.1327)).abs() < 1e-9, "{tt}");
    }
}

#[cfg(test)]
mod pair_tests {
    use super::*;

    /// The pair's inner-face gap is the cross-section's finger gap at every opening, it grows
    /// by twice the opening, and the inserted finger's centre line is the first of the loop.
    #[test]
    fn the_finger_pairs_gap_is_the_cross_sections_and_grows_with_the_opening() {
        let m = crate::robot::urdf::baxter().unwrap();
        for arm in ["left", "right"] {
            let max = max_opening_m(&m, arm).unwrap();
            let g0 = finger_pair(&m, arm, 0.0).unwrap().gap_m();
            for o in [0.0, 0.005, 0.01, max] {
                let p = finger_pair(&m, arm, o).unwrap();
                let c = cross_section(&m, arm, o).unwrap();
                assert!(
                    (p.gap_m() - c.finger_gap_m).abs() < 1e-9,
                    "{arm} {o}: {p:?} {c:?}"
                );
                assert!(
                    (p.gap_m() - (g0 + 2.0 * o)).abs() < 1e-9,
                    "{arm} {o}: {p:?}"
                );
                let l = p.loop_points();
                assert!(l[1][2] > l[0][2] + 0.05 && l[0][2] == l[3][2]);
            }
        }
    }
}
