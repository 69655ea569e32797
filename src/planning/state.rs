//! The robot state as a Baxter publishes it (`/robot/joint_states`: names and positions of every
//! joint) turned into the planner's joint vectors: extra joints (head, torso, grippers) are
//! accepted, every joint of the arm is required, a value a little past a limit is clamped and
//! reported, farther is an error.

use serde::Serialize;

use crate::geometry::Real;
use crate::robot::model::RobotModel;

/// Joint names and positions (radians, metres for prismatic joints).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RobotState {
    pub names: Vec<String>,
    pub positions: Vec<Real>,
}

impl RobotState {
    /// From name-value pairs.
    pub fn from_pairs<S: AsRef<str>>(pairs: &[(S, Real)]) -> Self {
        RobotState {
            names: pairs.iter().map(|p| p.0.as_ref().to_string()).collect(),
            positions: pairs.iter().map(|p| p.1).collect(),
        }
    }

    /// Baxter untucked (the pose `tuck_arms.py -u` leaves the arms in).
    pub fn baxter_untucked() -> Self {
        let l = [-0.08, -1.0, -1.19, 1.94, 0.67, 1.03, -0.50];
        let r = [0.08, -1.0, 1.19, 1.94, -0.67, 1.03, 0.50];
        let mut pairs = Vec::new();
        for (arm, v) in [("left", l), ("right", r)] {
            for (j, x) in ["s0", "s1", "e0", "e1", "w0", "w1", "w2"].iter().zip(v) {
                pairs.push((format!("{arm}_{j}"), x));
            }
        }
        RobotState::from_pairs(&pairs)
    }

    /// Parses `NAME=VALUE,NAME=VALUE,...`.
    ///
    /// # Errors
    /// An entry without `=` or with a value that is not a number.
    pub fn parse(text: &str) -> Result<Self, StateError> {
        let mut s = RobotState::default();
        for item in text.split(',').map(str::trim).filter(|t| !t.is_empty()) {
            let (n, v) = item
                .split_once('=')
                .ok_or_else(|| StateError::Malformed(item.to_string()))?;
            let v: Real = v
                .trim()
                .parse()
                .map_err(|_| StateError::Malformed(item.to_string()))?;
            s.names.push(n.trim().to_string());
            s.positions.push(v);
        }
        Ok(s)
    }

    /// This state over `base` (another state, e.g. the defaults): our joints replace its.
    pub fn over(&self, base: &RobotState) -> RobotState {
        let mut out = base.clone();
        for (n, v) in self.names.iter().zip(&self.positions) {
            if let Some(i) = out.names.iter().position(|x| x == n) {
                out.positions[i] = *v;
            } else {
                out.names.push(n.clone());
                out.positions.push(*v);
            }
        }
        out
    }
}

/// A problem with the robot state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    #[error("robot state: {0:?} is not NAME=VALUE with a number")]
    Malformed(String),
    #[error("robot state: {names} names but {positions} positions")]
    LengthMismatch { names: usize, positions: usize },
    #[error("robot state: joint {0:?} is missing (every joint of the arm is required)")]
    MissingJoint(String),
    #[error("robot state: joint {name:?} is {value} (not finite)")]
    NotFinite { name: String, value: Real },
    #[error(
        "robot state: joint {name:?} is at {value:.4e} rad, outside its limits [{lower:.4}, {upper:.4}] by more than the tolerance {tolerance} rad"
    )]
    OutOfLimits {
        name: String,
        value: Real,
        lower: Real,
        upper: Real,
        tolerance: Real,
    },
}

/// A joint value moved onto its limit.
#[derive(Debug, Clone, Serialize)]
pub struct Clamped {
    pub joint: String,
    pub given: Real,
    pub used: Real,
}

/// The full model joint vector (every joint of the model, fixed ones 0) from the state: named
/// joints of the model take their values (unknown names are ignored), the `required` joints
/// must be present and within their limits up to `tolerance_rad` (then clamped).
///
/// # Errors
/// [`StateError`] naming the joint.
pub fn full_joint_vector(
    model: &RobotModel,
    state: &RobotState,
    required: &[String],
    tolerance_rad: Real,
) -> Result<(Vec<Real>, Vec<Clamped>), StateError> {
    if state.names.len() != state.positions.len() {
        return Err(StateError::LengthMismatch {
            names: state.names.len(),
            positions: state.positions.len(),
        });
    }
    let mut q = vec![0.0; model.joints.len()];
    for (n, &v) in state.names.iter().zip(&state.positions) {
        if let Some(j) = model.joint(n) {
            if !v.is_finite() {
                return Err(StateError::NotFinite {
                    name: n.clone(),
                    value: v,
                });
            }
            q[j] = v;
        }
    }
    let mut clamped = Vec::new();
    for name in required {
        let Some(j) = model.joint(name) else {
            return Err(StateError::MissingJoint(name.clone()));
        };
        let Some(k) = state.names.iter().position(|n| n == name) else {
            return Err(StateError::MissingJoint(name.clone()));
        };
        let v = state.positions[k];
        let l = model.joints[j].limits;
        if v < l.lower - tolerance_rad || v > l.upper + tolerance_rad {
            return Err(StateError::OutOfLimits {
                name: name.clone(),
                value: v,
                lower: l.lower,
                upper: l.upper,
                tolerance: tolerance_rad,
            });
        }
        let c = v.clamp(l.lower, l.upper);
        if c != v {
            clamped.push(Clamped {
                joint: name.clone(),
                given: v,
                used: c,
            });
        }
        q[j] = c;
    }
    Ok((q, clamped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::baxter;

    #[test]
    fn baxter_state_extra_missing_clamped_out_of_range() {
        let m = baxter().unwrap();
        let req: Vec<String> = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]
            .iter()
            .map(|j| format!("left_{j}"))
            .collect();
        let mut s = RobotState::baxter_untucked();
        s.names.push("head_pan".into());
        s.positions.push(0.1);
        s.names.push("torso_t0".into());
        s.positions.push(0.0);
        let (q, c) = full_joint_vector(&m, &s, &req, 0.01).unwrap();
        assert!(c.is_empty());
        assert_eq!(q[m.joint("left_e1").unwrap()], 1.94);
        // Slightly past the upper limit of e1 (2.618): clamped and reported.
        let s2 = RobotState::parse("left_e1=2.625").unwrap().over(&s);
        let (q2, c2) = full_joint_vector(&m, &s2, &req, 0.01).unwrap();
        assert_eq!(c2.len(), 1);
        assert!((q2[m.joint("left_e1").unwrap()] - 2.618).abs() < 1e-9);
        // Farther: an error naming the joint.
        let s3 = RobotState::parse("left_e1=2.7").unwrap().over(&s);
        let e = full_joint_vector(&m, &s3, &req, 0.01).unwrap_err();
        assert!(e.to_string().contains("left_e1"), "{e}");
        // Missing.
        let s4 = RobotState::parse("left_s0=0").unwrap();
        assert!(matches!(
            full_joint_vector(&m, &s4, &req, 0.01),
            Err(StateError::MissingJoint(_))
        ));
        assert!(RobotState::parse("left_s0").is_err());
        assert!(RobotState::parse("left_s0=abc").is_err());
    }
}
