//! UR-type 6-DoF kinematics: standard-DH forward kinematics, closed-form 8-branch inverse
//! kinematics (Hawkins / `ur_kin` family, re-derived for the standard DH base frame), the
//! geometric Jacobian, and the ARM-95 / UR5e presets with their controller joint mappings.
//!
//! Conventions: `q` are controller joint angles (what the arm reports and accepts); the DH angle
//! of joint i is `θ_i = sign_i·q_i + offset_i`. The flange frame is the DH frame 6, optionally
//! flipped by `Rx(π)` (ARM-95's URDF). The pen tip sits `tool_m` along the flange z axis.

// Joint loops index several parallel arrays at once; iterator zips would hide that.
#![allow(clippy::needless_range_loop)]

use crate::model::{JOINTS, JointLimits, Joints};
use nalgebra::{Matrix3, Matrix6, Vector3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// The UR-type standard DH lengths (m). α is fixed to [π/2, 0, 0, π/2, −π/2, 0].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhParams {
    pub d1: f64,
    pub a2: f64,
    pub a3: f64,
    pub d4: f64,
    pub d5: f64,
    pub d6: f64,
}

/// A rigid transform: rotation and translation (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Self {
        Pose { rot: Matrix3::identity(), pos: Vector3::zeros() }
    }
    pub fn mul(&self, o: &Pose) -> Pose {
        Pose { rot: self.rot * o.rot, pos: self.pos + self.rot * o.pos }
    }
    pub fn inverse(&self) -> Pose {
        let rt = self.rot.transpose();
        Pose { rot: rt, pos: -(rt * self.pos) }
    }
}

/// Why a pose has no IK solution on a branch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IkFailure {
    /// The wrist centre is inside the shoulder cylinder (radius |d4|) around the J1 axis.
    ShoulderCylinder { radius_m: f64 },
    /// The elbow cannot span the shoulder–wrist distance (|cos θ3| > 1).
    ElbowReach { cos_theta3: f64 },
    /// No 2π-equivalent of this joint (0-based) lies within its limits.
    JointLimit { joint: usize, value: f64 },
    /// The FK of the answer misses the target by this much (m); a numerical failure.
    FkMismatch { error_m: f64 },
}

/// One IK answer with the singularity margins the solver saw on the way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub q: Joints,
    /// 0..8: bit 2 = shoulder (θ1 choice), bit 1 = wrist (θ5 sign), bit 0 = elbow (θ3 sign).
    pub branch: u8,
    /// |sin θ5| (wrist singularity at 0).
    pub sin5: f64,
    /// |sin θ3| (elbow singularity at 0: arm stretched or folded).
    pub sin3: f64,
    /// Horizontal distance of the wrist point p05 from the J1 axis minus |d4| (m); the
    /// shoulder singularity is at 0.
    pub shoulder_m: f64,
}

/// A UR-type arm: DH lengths, controller joint mapping, flange convention, tool and limits.
#[derive(Debug, Clone)]
pub struct UrArm {
    pub name: &'static str,
    pub dh: DhParams,
    pub sign: [f64; JOINTS],
    pub offset: [f64; JOINTS],
    /// T_flange = T_DH6 · Rx(π) (ARM-95 URDF) instead of T_DH6 (UR).
    pub flange_flip: bool,
    /// Pen length along the flange z (m).
    pub tool_m: f64,
    /// Nominal (unscaled) limits.
    pub limits: JointLimits,
}

/// IK answers are accepted only when their FK lands this close to the target (m).
pub const FK_CHECK_M: f64 = 1e-6;
/// Below this |sin θ5| the wrist angle θ6 is taken from the reference joints.
const WRIST_EPS: f64 = 1e-9;

const COS_ALPHA: [f64; 6] = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0];
const SIN_ALPHA: [f64; 6] = [1.0, 0.0, 0.0, 1.0, -1.0, 0.0];

impl UrArm {
    /// ARM-95 from the numeric fit of the public URDF. The limits are the
    /// URDF's literal 3.14 / 6.28, not π / 2π.
    #[allow(clippy::approx_constant)]
    pub fn arm95(tool_m: f64) -> Self {
        UrArm {
            name: "arm95",
            dh: DhParams { d1: 0.170, a2: -0.45999, a3: -0.37999, d4: 0.135, d5: 0.110, d6: 0.061 },
            sign: [1.0, -1.0, -1.0, -1.0, 1.0, -1.0],
            offset: [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, PI],
            flange_flip: true,
            tool_m,
            limits: JointLimits {
                position_min: [-3.14; 6],
                position_max: [3.14; 6],
                velocity: [3.14; 6],
                acceleration: [6.28; 6],
                tool_speed_mm_s: 250.0,
            },
        }
    }

    /// UR5e, official DH (UR FAQ) and the ROS 2 description's joint limits.
    pub fn ur5e(tool_m: f64) -> Self {
        let mut min = [-TAU; 6];
        let mut max = [TAU; 6];
        min[2] = -PI;
        max[2] = PI;
        UrArm {
            name: "ur5e",
            dh: DhParams {
                d1: 0.1625,
                a2: -0.425,
                a3: -0.3922,
                d4: 0.1333,
                d5: 0.0997,
                d6: 0.0996,
            },
            sign: [1.0; 6],
            offset: [0.0; 6],
            flange_flip: false,
            tool_m,
            limits: JointLimits {
                position_min: min,
                position_max: max,
                velocity: [PI; 6],
                acceleration: [PI; 6],
                tool_speed_mm_s: 250.0,
            },
        }
    }

    /// Longest possible distance from the shoulder (0, 0, d1) to the pen tip (m).
    pub fn max_reach_m(&self) -> f64 {
        let d = &self.dh;
        let planar = d.a2.abs() + d.a3.abs() + d.d5.abs();
        (planar * planar + d.d4 * d.d4).sqrt() + d.d6.abs() + self.tool_m.abs()
    }

    #[inline]
    pub fn theta(&self, q: &Joints) -> [f64; 6] {
        let mut t = [0.0; 6];
        for i in 0..6 {
            t[i] = self.sign[i] * q[i] + self.offset[i];
        }
        t
    }

    #[inline]
    fn dh_a(&self, i: usize) -> f64 {
        match i {
            1 => self.dh.a2,
            2 => self.dh.a3,
            _ => 0.0,
        }
    }

    #[inline]
    fn dh_d(&self, i: usize) -> f64 {
        match i {
            0 => self.dh.d1,
            3 => self.dh.d4,
            4 => self.dh.d5,
            5 => self.dh.d6,
            _ => 0.0,
        }
    }

    /// One standard-DH link transform Rz(θ)·Tz(d)·Tx(a)·Rx(α).
    #[inline]
    fn link(&self, i: usize, theta: f64) -> Pose {
        let (s, c) = theta.sin_cos();
        self.link_sc(i, s, c)
    }

    /// `link` from sin θ and cos θ already at hand (the IK has them).
    #[inline]
    fn link_sc(&self, i: usize, s: f64, c: f64) -> Pose {
        let (ca, sa) = (COS_ALPHA[i], SIN_ALPHA[i]);
        let a = self.dh_a(i);
        Pose {
            rot: Matrix3::new(c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca),
            pos: Vector3::new(a * c, a * s, self.dh_d(i)),
        }
    }

    /// DH frames 0..=6 in the base frame (frame 0 is the identity).
    pub fn frames(&self, q: &Joints) -> [Pose; 7] {
        let th = self.theta(q);
        let mut f = [Pose::identity(); 7];
        for i in 0..6 {
            f[i + 1] = f[i].mul(&self.link(i, th[i]));
        }
        f
    }

    /// DH frame 6 in the base frame.
    pub fn fk_dh(&self, q: &Joints) -> Pose {
        let th = self.theta(q);
        let mut t = self.link(0, th[0]);
        for (i, &th) in th.iter().enumerate().skip(1) {
            t = t.mul(&self.link(i, th));
        }
        t
    }

    /// The flange frame (controller convention) in the base frame.
    pub fn fk_flange(&self, q: &Joints) -> Pose {
        let t = self.fk_dh(q);
        if self.flange_flip { flip_x(&t) } else { t }
    }

    /// The pen tip in the base frame (m).
    pub fn fk_tip(&self, q: &Joints) -> Vector3<f64> {
        let f = self.fk_flange(q);
        f.pos + f.rot.column(2) * self.tool_m
    }

    /// The DH-6 pose that puts the pen tip at `tip` with flange orientation `flange_rot`.
    pub fn dh_target(&self, tip: &Vector3<f64>, flange_rot: &Matrix3<f64>) -> Pose {
        let pos = tip - flange_rot.column(2) * self.tool_m;
        let flange = Pose { rot: *flange_rot, pos };
        if self.flange_flip { flip_x(&flange) } else { flange }
    }

    /// Closed-form IK of a DH-6 target on one branch; joints wrapped to the 2π-equivalent nearest
    /// `q_ref` within limits; the answer is verified by FK.
    pub fn ik_branch(
        &self,
        target: &Pose,
        branch: u8,
        q_ref: &Joints,
    ) -> Result<IkSolution, IkFailure> {
        self.ik_branch_inner(target, branch, q_ref, true)
    }

    /// [`Self::ik_branch`] without the FK check of the answer: for estimates that only need
    /// joint displacements (a numerical failure there misestimates, it moves nothing).
    pub fn ik_branch_unverified(
        &self,
        target: &Pose,
        branch: u8,
        q_ref: &Joints,
    ) -> Result<IkSolution, IkFailure> {
        self.ik_branch_inner(target, branch, q_ref, false)
    }

    #[inline]
    fn ik_branch_inner(
        &self,
        target: &Pose,
        branch: u8,
        q_ref: &Joints,
        verify: bool,
    ) -> Result<IkSolution, IkFailure> {
        let d = &self.dh;
        let r = &target.rot;
        let p = &target.pos;
        let z6 = r.column(2);
        // Wrist point p05: the J5 axis meets the J6 axis there.
        let p05 = p - z6 * d.d6;
        let rxy = (p05.x * p05.x + p05.y * p05.y).sqrt();
        if rxy < d.d4.abs() {
            return Err(IkFailure::ShoulderCylinder { radius_m: rxy });
        }
        let psi = p05.y.atan2(p05.x);
        let phi = (d.d4 / rxy).clamp(-1.0, 1.0).acos();
        let th1 = if branch & 4 == 0 { psi + FRAC_PI_2 + phi } else { psi + FRAC_PI_2 - phi };
        let (s1, c1) = th1.sin_cos();
        // z1 = (s1, −c1, 0): the common axis of J2..J4.
        let c5 = (z6.x * s1 - z6.y * c1).clamp(-1.0, 1.0);
        let th5 = if branch & 2 == 0 { c5.acos() } else { -c5.acos() };
        let s5 = if branch & 2 == 0 { (1.0 - c5 * c5).sqrt() } else { -(1.0 - c5 * c5).sqrt() };
        let th6 = if s5.abs() < WRIST_EPS {
            self.sign[5] * q_ref[5] + self.offset[5]
        } else {
            let x6 = r.column(0);
            let y6 = r.column(1);
            let zx = x6.x * s1 - x6.y * c1;
            let zy = y6.x * s1 - y6.y * c1;
            (-zy / s5).atan2(zx / s5)
        };
        // T14 = T01⁻¹ · T06 · T56⁻¹ · T45⁻¹ leaves the planar J2-J3-J4 chain.
        let t01 = self.link_sc(0, s1, c1);
        let t45 = self.link_sc(4, s5, c5);
        let (s6, c6) = th6.sin_cos();
        let t56 = self.link_sc(5, s6, c6);
        let t14 = t01.inverse().mul(target).mul(&t56.inverse()).mul(&t45.inverse());
        let (px, py) = (t14.pos.x, t14.pos.y);
        let c3 = (px * px + py * py - d.a2 * d.a2 - d.a3 * d.a3) / (2.0 * d.a2 * d.a3);
        if c3.abs() > 1.0 + 1e-12 {
            return Err(IkFailure::ElbowReach { cos_theta3: c3 });
        }
        let c3 = c3.clamp(-1.0, 1.0);
        let th3 = if branch & 1 == 0 { c3.acos() } else { -c3.acos() };
        let s3 = if branch & 1 == 0 { (1.0 - c3 * c3).sqrt() } else { -(1.0 - c3 * c3).sqrt() };
        let th2 = py.atan2(px) - (d.a3 * s3).atan2(d.a2 + d.a3 * c3);
        let th234 = t14.rot[(1, 0)].atan2(t14.rot[(0, 0)]);
        let th4 = th234 - th2 - th3;
        let th = [th1, th2, th3, th4, th5, th6];
        let mut q = [0.0; 6];
        for i in 0..6 {
            let raw = self.sign[i] * (th[i] - self.offset[i]);
            q[i] = self
                .wrap_joint(i, raw, q_ref[i])
                .ok_or(IkFailure::JointLimit { joint: i, value: raw })?;
        }
        if verify {
            // FK of the wrapped answer; θ1, θ3, θ5 and θ6 differ from the IK's by whole turns,
            // so their sines and cosines are reused and only θ2 and θ4 are evaluated.
            let th_q = self.theta(&q);
            let (s2, c2) = th_q[1].sin_cos();
            let (s4, c4) = th_q[3].sin_cos();
            let check = self
                .link_sc(0, s1, c1)
                .mul(&self.link_sc(1, s2, c2))
                .mul(&self.link_sc(2, s3, c3))
                .mul(&self.link_sc(3, s4, c4))
                .mul(&t45)
                .mul(&t56);
            let err = (check.pos - p).norm() + (check.rot - r).abs().max() * 0.1;
            if err.is_nan() || err > FK_CHECK_M {
                return Err(IkFailure::FkMismatch { error_m: err });
            }
        }
        Ok(IkSolution { q, branch, sin5: s5.abs(), sin3: s3.abs(), shoulder_m: rxy - d.d4.abs() })
    }

    /// All valid IK answers (up to 8), in branch order.
    pub fn ik_all(&self, target: &Pose, q_ref: &Joints) -> Vec<IkSolution> {
        (0..8).filter_map(|b| self.ik_branch(target, b, q_ref).ok()).collect()
    }

    /// The answer nearest to `q_ref` (max-norm of the joint difference).
    pub fn ik_nearest(&self, target: &Pose, q_ref: &Joints) -> Option<IkSolution> {
        self.ik_all(target, q_ref)
            .into_iter()
            .min_by(|a, b| joint_distance(&a.q, q_ref).total_cmp(&joint_distance(&b.q, q_ref)))
    }

    /// The 2π-equivalent of `raw` nearest `reference` within the joint's position limits.
    pub fn wrap_joint(&self, joint: usize, raw: f64, reference: f64) -> Option<f64> {
        let lo = self.limits.position_min[joint];
        let hi = self.limits.position_max[joint];
        let base = reference + wrap_pi(raw - reference);
        // `base` is the equivalent nearest the reference; the others only when it is out.
        if base >= lo && base <= hi {
            return Some(base);
        }
        [base, base - TAU, base + TAU, base - 2.0 * TAU, base + 2.0 * TAU]
            .into_iter()
            .filter(|v| *v >= lo && *v <= hi)
            .min_by(|a, b| (a - reference).abs().total_cmp(&(b - reference).abs()))
    }

    /// Geometric Jacobian of the pen tip (rows: linear m/rad, angular rad/rad) w.r.t. `q`.
    pub fn jacobian(&self, q: &Joints) -> Matrix6<f64> {
        let f = self.frames(q);
        let fl = if self.flange_flip { flip_x(&f[6]) } else { f[6] };
        let tip = fl.pos + fl.rot.column(2) * self.tool_m;
        let mut j = Matrix6::zeros();
        for i in 0..6 {
            let z: Vector3<f64> = f[i].rot.column(2).into();
            let lin = z.cross(&(tip - f[i].pos)) * self.sign[i];
            let ang = z * self.sign[i];
            for k in 0..3 {
                j[(k, i)] = lin[k];
                j[(k + 3, i)] = ang[k];
            }
        }
        j
    }

    /// Condition number σ_max/σ_min of the tip Jacobian (∞ at a singularity).
    pub fn condition_number(&self, q: &Joints) -> f64 {
        let sv = self.jacobian(q).singular_values();
        let max = sv.max();
        let min = sv.min();
        if min <= 0.0 { f64::INFINITY } else { max / min }
    }
}

/// `pose · Rx(π)`: flips the y and z axes.
#[inline]
fn flip_x(t: &Pose) -> Pose {
    let mut rot = t.rot;
    for k in 0..3 {
        rot[(k, 1)] = -rot[(k, 1)];
        rot[(k, 2)] = -rot[(k, 2)];
    }
    Pose { rot, pos: t.pos }
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    // IK differences are within a few turns: subtract instead of the (slow) fmod.
    let mut x = if a.abs() <= 4.0 * TAU {
        let mut v = a;
        while v > PI {
            v -= TAU;
        }
        while v <= -PI {
            v += TAU;
        }
        return v;
    } else {
        a % TAU
    };
    if x > PI {
        x -= TAU;
    } else if x <= -PI {
        x += TAU;
    }
    x
}

/// Max-norm joint distance (rad).
#[inline]
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dh_link_matches_textbook_form() {
        let arm = UrArm::ur5e(0.0);
        let l = arm.link(0, 0.3);
        // Rx(π/2) after Rz(0.3): the y axis of the new frame is the old z.
        assert!((l.rot.column(1) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
        assert!((l.pos.z - 0.1625).abs() < 1e-12);
    }

    #[test]
    fn wrap_pi_lands_in_half_open_interval() {
        for a in [0.0, PI, -PI, 3.0 * PI, 7.5, -7.5, 100.0, -100.0, 1e6] {
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} → {w}");
            assert!(((a - w) / TAU - ((a - w) / TAU).round()).abs() < 1e-9, "{a} → {w}");
        }
    }

    #[test]
    fn wrap_prefers_reference_neighbourhood() {
        let arm = UrArm::ur5e(0.0);
        let v = arm.wrap_joint(0, -0.1, 6.0).unwrap();
        assert!((v - (TAU - 0.1)).abs() < 1e-12);
        // The equivalent above 2π is out of range: fall back to the in-range one.
        assert!((arm.wrap_joint(0, 0.1, 6.0).unwrap() - 0.1).abs() < 1e-12);
        // The elbow is limited to ±π: no 2π shift allowed there.
        assert!(arm.wrap_joint(2, 3.0, 3.0).is_some());
        assert!(UrArm::arm95(0.0).wrap_joint(0, 3.1405, 3.1).is_none());
    }
}
