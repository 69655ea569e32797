//! Forward kinematics and the geometric Jacobian of a serial chain, on nalgebra in f64.
//!
//! A [`Kinematics`] is prepared once per chain: consecutive fixed joints are folded into the
//! next movable joint's origin, so evaluation is one rotation and one product per movable joint
//! and allocates nothing.

use nalgebra::{Matrix6xX, Translation3, UnitQuaternion};

use crate::geometry::{Iso3, Real, Vec3};
use crate::robot::error::RobotError;
use crate::robot::model::{Chain, JointKind, Limits, RobotModel};

/// Most movable joints a chain may have (keeps evaluation on the stack).
pub const MAX_DOF: usize = 16;

#[derive(Debug, Clone)]
struct Segment {
    /// Transform from the previous movable joint's frame (after its motion) to this joint's frame.
    origin: Iso3,
    axis: Vec3,
    prismatic: bool,
}

/// Prepared kinematics of one chain.
#[derive(Debug, Clone)]
pub struct Kinematics {
    segments: Vec<Segment>,
    /// From the last movable joint's frame to the tip link.
    tip: Iso3,
    /// Limits of the movable joints, in order.
    pub limits: Vec<Limits>,
    /// Names of the movable joints, in order.
    pub joint_names: Vec<String>,
    /// Link name after each movable joint (its child), and the tip.
    pub link_names: Vec<String>,
}

impl Kinematics {
    /// Prepares the chain `base` to `tip` of `model`.
    ///
    /// # Errors
    /// Missing links, no chain, or more than [`MAX_DOF`] movable joints.
    pub fn new(model: &RobotModel, base: &str, tip: &str) -> Result<Self, RobotError> {
        let chain: Chain = model.chain(base, tip)?;
        if chain.active.len() > MAX_DOF {
            return Err(RobotError::BadJoint {
                joint: tip.into(),
                message: format!(
                    "chain has {} movable joints, at most {MAX_DOF}",
                    chain.active.len()
                ),
            });
        }
        let mut segments = Vec::new();
        let mut acc = Iso3::identity();
        let mut limits = Vec::new();
        let mut joint_names = Vec::new();
        let mut link_names = Vec::new();
        for &j in &chain.joints {
            let jt = &model.joints[j];
            acc *= jt.parent_from_joint;
            if jt.kind == JointKind::Fixed {
                continue;
            }
            segments.push(Segment {
                origin: acc,
                axis: model.axis(j),
                prismatic: jt.kind == JointKind::Prismatic,
            });
            acc = Iso3::identity();
            limits.push(jt.limits);
            joint_names.push(jt.name.clone());
            link_names.push(model.links[jt.child].name.clone());
        }
        Ok(Kinematics {
            segments,
            tip: acc,
            limits,
            joint_names,
            link_names,
        })
    }

    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.segments.len()
    }

    fn check(&self, q: &[Real]) -> Result<(), RobotError> {
        if q.len() != self.dof() {
            return Err(RobotError::WrongJointCount {
                expected: self.dof(),
                got: q.len(),
            });
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(RobotError::NonFiniteJoint { index: i });
        }
        Ok(())
    }

    #[inline]
    fn motion(s: &Segment, q: Real) -> Iso3 {
        if s.prismatic {
            Iso3::from_parts(Translation3::from(s.axis * q), UnitQuaternion::identity())
        } else {
            Iso3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_scaled_axis(s.axis * q),
            )
        }
    }

    /// `base_from_tip` for joint values `q` (no checks: the hot path).
    #[inline]
    pub fn tip_pose_unchecked(&self, q: &[Real]) -> Iso3 {
        let mut t = Iso3::identity();
        for (s, &qi) in self.segments.iter().zip(q) {
            t = t * s.origin * Self::motion(s, qi);
        }
        t * self.tip
    }

    /// `base_from_tip`.
    ///
    /// # Errors
    /// Wrong number of values or a non-finite value.
    pub fn tip_pose(&self, q: &[Real]) -> Result<Iso3, RobotError> {
        self.check(q)?;
        Ok(self.tip_pose_unchecked(q))
    }

    /// Pose of the link after each movable joint, then the tip, in the base frame.
    ///
    /// # Errors
    /// As [`Kinematics::tip_pose`].
    pub fn link_poses(&self, q: &[Real]) -> Result<Vec<Iso3>, RobotError> {
        self.check(q)?;
        let mut out = Vec::with_capacity(self.dof() + 1);
        let mut t = Iso3::identity();
        for (s, &qi) in self.segments.iter().zip(q) {
            t = t * s.origin * Self::motion(s, qi);
            out.push(t);
        }
        out.push(t * self.tip);
        Ok(out)
    }

    /// Tip pose and geometric Jacobian (rows: linear velocity, angular velocity, base frame)
    /// written into `jac` (6 x dof), of the point `tip * tool` when a tool offset is given.
    pub fn jacobian_into(&self, q: &[Real], tool: &Iso3, jac: &mut [[Real; 6]; MAX_DOF]) -> Iso3 {
        let mut t = Iso3::identity();
        let mut axes = [Vec3::zeros(); MAX_DOF];
        let mut origins = [Vec3::zeros(); MAX_DOF];
        for (i, (s, &qi)) in self.segments.iter().zip(q).enumerate() {
            let frame = t * s.origin;
            axes[i] = frame.rotation * s.axis;
            origins[i] = frame.translation.vector;
            t = frame * Self::motion(s, qi);
        }
        let end = t * self.tip * tool;
        let p = end.translation.vector;
        for i in 0..self.dof() {
            let (z, o) = (axes[i], origins[i]);
            let (v, w) = if self.segments[i].prismatic {
                (z, Vec3::zeros())
            } else {
                (z.cross(&(p - o)), z)
            };
            jac[i] = [v.x, v.y, v.z, w.x, w.y, w.z];
        }
        end
    }

    /// The geometric Jacobian as a matrix (6 x dof).
    ///
    /// # Errors
    /// As [`Kinematics::tip_pose`].
    pub fn jacobian(&self, q: &[Real]) -> Result<Matrix6xX<Real>, RobotError> {
        self.check(q)?;
        let mut j = [[0.0; 6]; MAX_DOF];
        self.jacobian_into(q, &Iso3::identity(), &mut j);
        Ok(Matrix6xX::from_fn(self.dof(), |r, c| j[c][r]))
    }

    /// The middle of each joint's range (0 for unbounded joints).
    pub fn mid_range(&self) -> Vec<Real> {
        self.limits
            .iter()
            .map(|l| {
                if l.lower.is_finite() && l.upper.is_finite() {
                    0.5 * (l.lower + l.upper)
                } else {
                    0.0
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::baxter;

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = baxter().unwrap();
        let k = Kinematics::new(&m, "base", "left_gripper").unwrap();
        let q = [0.3, -0.5, 0.2, 1.1, -0.4, 0.7, 0.1];
        let j = k.jacobian(&q).unwrap();
        let t0 = k.tip_pose(&q).unwrap();
        let h = 1e-7;
        for c in 0..7 {
            let mut qh = q;
            qh[c] += h;
            let t1 = k.tip_pose(&qh).unwrap();
            let dv = (t1.translation.vector - t0.translation.vector) / h;
            let dw = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((j[(r, c)] - dv[r]).abs() < 1e-5, "v {r} {c}");
                assert!((j[(r + 3, c)] - dw[r]).abs() < 1e-5, "w {r} {c}");
            }
        }
    }
}
