//! Analytic two-bone inverse kinematics (hip-knee-ankle, shoulder-elbow-wrist), batched.
//!
//! A chain is three joints `root -> mid -> end`; the solver moves `mid` and `end` so that `end`
//! lands on a target while both bone lengths stay exactly what they were. The bend plane is the
//! current one carried along by the smallest swing of the chain (so a knee keeps bending the way
//! it bent), unless a pole point says where the middle joint should bend towards. Targets out of
//! reach give the fully stretched (or, when too close, fully folded) chain pointing at them.
//!
//! The world-frame rotations returned for the two bones take the old bone directions to the new
//! ones and share how they move the bend-plane normal, so the middle joint's rotation relative
//! to the root's is a pure hinge about the bend axis -- what a skinned knee or elbow expects.
//!
//! float64 storage is solved in f64. float32 storage is solved by a float32 lane kernel (16
//! chains per AVX-512 register) whose cancelling quantities -- squared lengths, the sine at the
//! root, the bend-plane and pole normals -- are formed in f64 from the exact differences of the
//! f32 inputs; chains near a degenerate case where f32 rounding would be amplified (a swing
//! within ~16 degrees of a half turn, a target within 1e-4 of the full or folded reach, nearly
//! straight chains, poles near the root-target line, lengths beyond 1e15 whose f32 products
//! could overflow, non-finite input) are solved again in f64. float32 results agree with the
//! f64 solution of the same chains to 16 f32 ulps (16 x 1.2e-7 = 1.9e-6) on rotation entries
//! and to that times the chain's size (|root| + both bones) on positions; a reached end is the
//! target itself.

use rayon::prelude::*;

/// Bones shorter than this (metres) count as zero-length: their direction is undefined.
pub const MIN_BONE_LENGTH: f64 = 1e-9;
/// Sine of the angle between the two bones below which a chain counts as straight (or folded),
/// i.e. without a bend plane of its own.
const STRAIGHT_SINE: f64 = 1e-6;
/// Relative slack (of the chain's full length) within which a target counts as reached; it
/// absorbs rounding of targets placed exactly at full stretch.
const REACH_TOLERANCE: f64 = 1e-9;
/// The largest coordinate magnitude (metres) the solver accepts. Its largest intermediate is
/// the product of four lengths in the root sine (see [`sine_at_root`]), each at most ~3.5e60
/// for coordinates within ±1e60, so ~1.5e242: far from f64's 1.8e308. (Coordinates around
/// 1e160 overflowed the squared lengths to infinity and then NaN.)
pub const MAX_IK_COORDINATE: f64 = 1e60;
/// Chains per rayon task: large enough to amortise scheduling, small enough to balance 2+ cores.
const CHAINS_PER_TASK: usize = 8192;

/// Which bone of a chain an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bone {
    Upper,
    Lower,
}

impl std::fmt::Display for Bone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Bone::Upper => "upper (root -> mid)",
            Bone::Lower => "lower (mid -> end)",
        })
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("chain {chain}: root, mid, end, target and pole must be finite (found NaN or Inf)")]
    NonFinite { chain: usize },
    #[error("chain {chain}: coordinates must lie within ±{MAX_IK_COORDINATE:e} m (found {value:e}); beyond that the solver's products of lengths overflow float64")]
    OutOfRange { chain: usize, value: f64 },
    #[error("chain {chain}: the {bone} bone has zero length (< {MIN_BONE_LENGTH} m); root, mid and end must be distinct points")]
    ZeroLengthBone { chain: usize, bone: Bone },
    #[error("chain {chain}: the chain is straight (or folded flat), so it has no bend plane, and reaching the target needs a bend; pass `pole`, a point the middle joint should bend towards, off the root-target line")]
    UndefinedBendPlane { chain: usize },
    #[error("{what}")]
    Shape { what: String },
}

impl IkError {
    fn chain(&self) -> usize {
        match self {
            IkError::NonFinite { chain }
            | IkError::OutOfRange { chain, .. }
            | IkError::ZeroLengthBone { chain, .. }
            | IkError::UndefinedBendPlane { chain } => *chain,
            IkError::Shape { .. } => 0,
        }
    }
}

/// Storage types the solver reads and writes.
pub trait IkScalar: Copy + Send + Sync + 'static {
    fn to_f64(self) -> f64;
    fn from_f64(value: f64) -> Self;
    /// The values as f32 where the storage is f32 (which takes the float32 lane kernel).
    fn as_f32(values: &[Self]) -> Option<&[f32]>;
    fn as_f32_mut(values: &mut [Self]) -> Option<&mut [f32]>;
}

impl IkScalar for f32 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn from_f64(value: f64) -> Self {
        value as f32
    }
    fn as_f32(values: &[Self]) -> Option<&[f32]> {
        Some(values)
    }
    fn as_f32_mut(values: &mut [Self]) -> Option<&mut [f32]> {
        Some(values)
    }
}

impl IkScalar for f64 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn from_f64(value: f64) -> Self {
        value
    }
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

/// The input chains: each slice is `(N, 3)` row-major (`[x0, y0, z0, x1, ...]`).
#[derive(Clone, Copy)]
pub struct Chains<'a, T> {
    pub root: &'a [T],
    pub mid: &'a [T],
    pub end: &'a [T],
    pub target: &'a [T],
    /// Points the middle joints should bend towards, or `None` to keep each chain's bend plane.
    pub pole: Option<&'a [T]>,
}

/// Where the solution is written: `mid`/`end` are `(N, 3)`, the rotations `(N, 3, 3)`
/// row-major, `reached` `(N,)`.
pub struct SolutionMut<'a, T> {
    pub mid: &'a mut [T],
    pub end: &'a mut [T],
    pub root_rotation: &'a mut [T],
    pub mid_rotation: &'a mut [T],
    pub reached: &'a mut [bool],
}

/// An owned solution, the same layout as [`SolutionMut`].
#[derive(Debug, Clone)]
pub struct TwoBoneIk<T> {
    pub mid: Vec<T>,
    pub end: Vec<T>,
    pub root_rotation: Vec<T>,
    pub mid_rotation: Vec<T>,
    pub reached: Vec<bool>,
}

type Vec3 = [f64; 3];

#[inline(always)]
fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
#[inline(always)]
fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
/// The part of `v` perpendicular to the unit vector `axis`.
#[inline(always)]
fn perpendicular(v: Vec3, axis: Vec3) -> Vec3 {
    sub(v, scale(axis, dot(v, axis)))
}
#[inline(always)]
fn unit(v: Vec3) -> Vec3 {
    scale(v, 1.0 / norm(v))
}

/// Some unit vector perpendicular to the unit vector `axis` (the cross with the world axis it is
/// least aligned with, so the result is well conditioned).
fn any_perpendicular(axis: Vec3) -> Vec3 {
    let magnitudes = [axis[0].abs(), axis[1].abs(), axis[2].abs()];
    let least = if magnitudes[0] <= magnitudes[1] && magnitudes[0] <= magnitudes[2] {
        [1.0, 0.0, 0.0]
    } else if magnitudes[1] <= magnitudes[2] {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    unit(cross(axis, least))
}

/// Applies the smallest rotation taking unit `from` to unit `to` to `v`, where `v` is
/// perpendicular to `from`. When `to = -from` every half-turn about an axis perpendicular to
/// `from` qualifies; the one about `from x v` keeps the plane of `from` and `v`, giving `-v`.
#[inline(always)]
fn swing_perpendicular(from: Vec3, to: Vec3, v: Vec3) -> Vec3 {
    let cos = dot(from, to);
    if cos <= -1.0 + 1e-12 {
        return scale(v, -1.0);
    }
    // Rodrigues with the unnormalised axis k = from x to: |k|^2 = (1 - c)(1 + c), so the
    // (1 - c)/|k|^2 factor is 1/(1 + c), finite away from the antiparallel case above.
    let k = cross(from, to);
    add(add(scale(v, cos), cross(k, v)), scale(k, dot(k, v) / (1.0 + cos)))
}

/// Sine of the angle at the root of the triangle (upper, lower, reach), from the factored
/// 1 - cos^2 = (1 - cos)(1 + cos): sqrt(1 - cos^2) loses half the digits near a stretched or
/// folded chain (1e-8 instead of 0), the factors vanish exactly there.
#[inline(always)]
fn sine_at_root(upper: f64, lower: f64, reach: f64) -> f64 {
    let product = (reach + lower - upper) * (upper + lower - reach) * (upper + reach - lower) * (upper + reach + lower);
    let sine = product.max(0.0).sqrt() / (2.0 * upper * reach).max(f64::MIN_POSITIVE);
    // At the clamped ends the factor that should vanish can be left at rounding level.
    if reach >= upper + lower || reach <= (upper - lower).abs() { 0.0 } else { sine }
}

/// `sum_i new_i old_i^T` for two orthonormal frames given by their first and third axes:
/// the rotation taking `old_x -> new_x` and `old_z -> new_z`.
#[inline(always)]
fn frame_rotation(old_x: Vec3, old_z: Vec3, new_x: Vec3, new_z: Vec3) -> [f64; 9] {
    let old_y = cross(old_z, old_x);
    let new_y = cross(new_z, new_x);
    let mut r = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            r[3 * i + j] = new_x[i] * old_x[j] + new_y[i] * old_y[j] + new_z[i] * old_z[j];
        }
    }
    r
}

/// One solved chain, in f64.
#[derive(Debug, Clone, Copy)]
pub struct SolvedChain {
    pub mid: Vec3,
    pub end: Vec3,
    pub root_rotation: [f64; 9],
    pub mid_rotation: [f64; 9],
    pub reached: bool,
}

/// Solves one chain; `chain` is only used to name it in errors.
pub fn solve_chain(
    chain: usize,
    root: Vec3,
    mid: Vec3,
    end: Vec3,
    target: Vec3,
    pole: Option<Vec3>,
) -> Result<SolvedChain, IkError> {
    let finite = |v: Vec3| v.iter().all(|c| c.is_finite());
    if !(finite(root) && finite(mid) && finite(end) && finite(target) && pole.is_none_or(finite)) {
        return Err(IkError::NonFinite { chain });
    }
    let largest = [root, mid, end, target, pole.unwrap_or(root)]
        .iter()
        .flatten()
        .fold(0.0f64, |m, c| m.max(c.abs()));
    if largest > MAX_IK_COORDINATE {
        return Err(IkError::OutOfRange { chain, value: largest });
    }
    let upper = sub(mid, root);
    let lower = sub(end, mid);
    let upper_length = norm(upper);
    let lower_length = norm(lower);
    if upper_length < MIN_BONE_LENGTH {
        return Err(IkError::ZeroLengthBone { chain, bone: Bone::Upper });
    }
    if lower_length < MIN_BONE_LENGTH {
        return Err(IkError::ZeroLengthBone { chain, bone: Bone::Lower });
    }
    let upper_dir = scale(upper, 1.0 / upper_length);
    let lower_dir = scale(lower, 1.0 / lower_length);

    // The old chain's frame: x from root to end, y towards the middle joint within the bend plane.
    let root_to_end = sub(end, root);
    let root_to_end_length = norm(root_to_end);
    let old_x = if root_to_end_length >= MIN_BONE_LENGTH {
        scale(root_to_end, 1.0 / root_to_end_length)
    } else {
        upper_dir // folded flat with equal bones: the end sits on the root
    };
    let has_bend_plane = norm(cross(upper_dir, lower_dir)) > STRAIGHT_SINE;
    let old_y = if has_bend_plane { Some(unit(perpendicular(upper, old_x))) } else { None };

    // The new chain: the end goes as far along root->target as the bones allow.
    let to_target = sub(target, root);
    let target_distance = norm(to_target);
    let axis = if target_distance >= MIN_BONE_LENGTH {
        scale(to_target, 1.0 / target_distance)
    } else {
        old_x // a target on the root has no direction: keep the chain's
    };
    let shortest = (upper_length - lower_length).abs();
    let longest = upper_length + lower_length;
    // max/min rather than `clamp`, which panics on NaN bounds (none can arise after the range
    // check above, but a panic is never the right answer).
    let reach = target_distance.max(shortest).min(longest);
    let reached = (target_distance - reach).abs() <= REACH_TOLERANCE * longest;
    // Law of cosines for the angle at the root between the axis and the upper bone.
    let cos_root = if reach >= MIN_BONE_LENGTH {
        ((upper_length * upper_length + reach * reach - lower_length * lower_length)
            / (2.0 * upper_length * reach))
            .clamp(-1.0, 1.0)
    } else {
        1.0 // equal bones folded onto the root: the middle joint may go anywhere; keep it on the axis
    };
    let sin_root = sine_at_root(upper_length, lower_length, reach);

    let pole_direction = pole.and_then(|p| {
        let offset = sub(p, root);
        let across = perpendicular(offset, axis);
        let across_length = norm(across);
        (across_length > STRAIGHT_SINE * norm(offset) && across_length >= MIN_BONE_LENGTH)
            .then(|| scale(across, 1.0 / across_length))
    });
    let bend = match (pole_direction, old_y) {
        (Some(direction), _) => direction,
        (None, Some(y)) => unit(perpendicular(swing_perpendicular(old_x, axis, y), axis)),
        (None, None) if sin_root <= STRAIGHT_SINE => any_perpendicular(axis),
        (None, None) => return Err(IkError::UndefinedBendPlane { chain }),
    };
    // A chain without a bend plane takes the one the new chain gets, carried back by the same
    // smallest swing, so its rotations are that swing plus a hinge.
    let old_y = old_y
        .unwrap_or_else(|| unit(perpendicular(swing_perpendicular(axis, old_x, bend), old_x)));

    let new_upper_dir = add(scale(axis, cos_root), scale(bend, sin_root));
    let new_mid = add(root, scale(new_upper_dir, upper_length));
    let new_end = add(root, scale(axis, reach));
    let new_lower_dir = unit(sub(new_end, new_mid));

    let old_normal = cross(old_x, old_y);
    let new_normal = cross(axis, bend);
    // Re-orthogonalise the normal against each bone: exact for planar chains up to rounding, and
    // it keeps the rotations orthonormal for nearly straight ones.
    let root_rotation = frame_rotation(
        upper_dir,
        unit(perpendicular(old_normal, upper_dir)),
        new_upper_dir,
        unit(perpendicular(new_normal, new_upper_dir)),
    );
    let mid_rotation = frame_rotation(
        lower_dir,
        unit(perpendicular(old_normal, lower_dir)),
        new_lower_dir,
        unit(perpendicular(new_normal, new_lower_dir)),
    );
    Ok(SolvedChain { mid: new_mid, end: new_end, root_rotation, mid_rotation, reached })
}

#[inline(always)]
fn read3<T: IkScalar>(values: &[T], i: usize) -> Vec3 {
    [values[3 * i].to_f64(), values[3 * i + 1].to_f64(), values[3 * i + 2].to_f64()]
}

#[inline(always)]
fn write<T: IkScalar, const K: usize>(out: &mut [T], values: &[f64; K]) {
    for (o, v) in out.iter_mut().zip(values) {
        *o = T::from_f64(*v);
    }
}

fn check_lengths<T>(chains: &Chains<'_, T>, out: &SolutionMut<'_, T>) -> Result<usize, IkError> {
    let n = chains.root.len() / 3;
    let mut inputs = vec![("root", chains.root), ("mid", chains.mid), ("end", chains.end), ("target", chains.target)];
    if let Some(pole) = chains.pole {
        inputs.push(("pole", pole));
    }
    for (name, values) in inputs {
        if values.len() != 3 * n || values.len() % 3 != 0 {
            return Err(IkError::Shape {
                what: format!("{name} must hold {n} chains of 3 coordinates ({} values), got {}", 3 * n, values.len()),
            });
        }
    }
    let outputs = [
        ("mid", out.mid.len(), 3 * n),
        ("end", out.end.len(), 3 * n),
        ("root_rotation", out.root_rotation.len(), 9 * n),
        ("mid_rotation", out.mid_rotation.len(), 9 * n),
        ("reached", out.reached.len(), n),
    ];
    for (name, got, expected) in outputs {
        if got != expected {
            return Err(IkError::Shape { what: format!("output {name} must hold {expected} values, got {got}") });
        }
    }
    Ok(n)
}

/// Chains solved side by side by the lane kernel: one AVX-512 register of f64.
const LANES: usize = 8;

/// One task's share of the outputs: chains `first..first + reached.len()`.
struct TaskOut<'a, T> {
    first: usize,
    mid: &'a mut [T],
    end: &'a mut [T],
    root_rotation: &'a mut [T],
    mid_rotation: &'a mut [T],
    reached: &'a mut [bool],
}

impl<T: IkScalar> TaskOut<'_, T> {
    #[inline(always)]
    fn store(&mut self, local: usize, solved: &SolvedChain) {
        write(&mut self.mid[3 * local..3 * local + 3], &solved.mid);
        write(&mut self.end[3 * local..3 * local + 3], &solved.end);
        write(&mut self.root_rotation[9 * local..9 * local + 9], &solved.root_rotation);
        write(&mut self.mid_rotation[9 * local..9 * local + 9], &solved.mid_rotation);
        self.reached[local] = solved.reached;
    }
}

#[inline(always)]
fn solve_one<T: IkScalar>(chains: &Chains<'_, T>, i: usize) -> Result<SolvedChain, IkError> {
    solve_chain(
        i,
        read3(chains.root, i),
        read3(chains.mid, i),
        read3(chains.end, i),
        read3(chains.target, i),
        chains.pole.map(|p| read3(p, i)),
    )
}

/// Outputs of the lane kernel, structure-of-arrays: 3 mid + 3 end + 9 + 9 rotation entries.
struct Lanes {
    values: [[f64; LANES]; 24],
    reached: [bool; LANES],
    /// Whether the lane is in the regular case the kernel handles; others go to [`solve_chain`].
    regular: [bool; LANES],
}

/// [`solve_chain`]'s regular case (a bent chain, a target off the root, a usable pole, a swing
/// short of a half turn) for [`LANES`] chains, written without branches so that LLVM turns the
/// lane loop into vector code. One chain at a time is bound by the latency of its dozen
/// dependent square roots and divisions; independent chains side by side hide it.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
fn solve_lanes<const POLE: bool>(input: &[[[f64; LANES]; 3]; 5], out: &mut Lanes) {
    for l in 0..LANES {
        let v = |k: usize| [input[k][0][l], input[k][1][l], input[k][2][l]];
        let (root, mid, end, target, pole) = (v(0), v(1), v(2), v(3), v(4));
        // x * 0 is 0 for finite x and NaN for NaN/Inf: one comparison tests every input.
        let mut finite_probe = 0.0;
        let mut largest = 0.0f64;
        for point in [root, mid, end, target, pole].iter().take(if POLE { 5 } else { 4 }) {
            finite_probe += (point[0] + point[1] + point[2]) * 0.0;
            largest = largest.max(point[0].abs()).max(point[1].abs()).max(point[2].abs());
        }
        let upper = sub(mid, root);
        let lower = sub(end, mid);
        let upper_length = norm(upper);
        let lower_length = norm(lower);
        let inverse_lower = 1.0 / lower_length;
        let upper_dir = scale(upper, 1.0 / upper_length);
        let lower_dir = scale(lower, inverse_lower);
        let root_to_end = sub(end, root);
        let root_to_end_length = norm(root_to_end);
        let old_x = scale(root_to_end, 1.0 / root_to_end_length);
        let bend_sine = cross(upper_dir, lower_dir);
        let old_y = unit(perpendicular(upper, old_x));
        let to_target = sub(target, root);
        let target_distance = norm(to_target);
        let axis = scale(to_target, 1.0 / target_distance);
        let shortest = (upper_length - lower_length).abs();
        let longest = upper_length + lower_length;
        let reach = target_distance.max(shortest).min(longest);
        // sine_at_root's formula, sharing the one division with the cosine.
        let inverse_twice_product = 1.0 / (2.0 * upper_length * reach);
        let cos_root = ((upper_length * upper_length + reach * reach - lower_length * lower_length)
            * inverse_twice_product)
            .clamp(-1.0, 1.0);
        let sine_product = (reach + lower_length - upper_length)
            * (upper_length + lower_length - reach)
            * (upper_length + reach - lower_length)
            * (upper_length + reach + lower_length);
        let sin_root = if reach >= longest || reach <= shortest {
            0.0
        } else {
            sine_product.max(0.0).sqrt() * inverse_twice_product
        };
        let (bend, bend_ok) = if POLE {
            let offset = sub(pole, root);
            let across = perpendicular(offset, axis);
            let across_length = norm(across);
            (
                scale(across, 1.0 / across_length),
                across_length > STRAIGHT_SINE * norm(offset) && across_length >= MIN_BONE_LENGTH,
            )
        } else {
            let cos = dot(old_x, axis);
            let k = cross(old_x, axis);
            let swung = add(add(scale(old_y, cos), cross(k, old_y)), scale(k, dot(k, old_y) / (1.0 + cos)));
            // A rotation keeps old_y unit and perpendicular to the new axis; its rounding grows
            // like 1/(1 + cos), so swings within ~2.5 degrees of a half turn go to the careful
            // one-chain solver, which re-orthonormalises.
            (swung, cos > -1.0 + 1e-3)
        };
        let new_upper_dir = add(scale(axis, cos_root), scale(bend, sin_root));
        let new_mid = add(root, scale(new_upper_dir, upper_length));
        let new_end = add(root, scale(axis, reach));
        // |new_end - new_mid| is the lower bone's length by construction: no square root.
        let new_lower_dir = scale(sub(new_end, new_mid), inverse_lower);
        let old_normal = cross(old_x, old_y);
        let new_normal = cross(axis, bend);
        let root_rotation = frame_rotation(upper_dir, old_normal, new_upper_dir, new_normal);
        let mid_rotation = frame_rotation(lower_dir, old_normal, new_lower_dir, new_normal);
        out.regular[l] = finite_probe == 0.0
            && largest <= MAX_IK_COORDINATE
            && upper_length >= MIN_BONE_LENGTH
            && lower_length >= MIN_BONE_LENGTH
            && root_to_end_length >= MIN_BONE_LENGTH
            && dot(bend_sine, bend_sine) > STRAIGHT_SINE * STRAIGHT_SINE
            && target_distance >= MIN_BONE_LENGTH
            && reach >= MIN_BONE_LENGTH
            && bend_ok;
        out.reached[l] = (target_distance - reach).abs() <= REACH_TOLERANCE * longest;
        for k in 0..3 {
            out.values[k][l] = new_mid[k];
            out.values[3 + k][l] = new_end[k];
        }
        for k in 0..9 {
            out.values[6 + k][l] = root_rotation[k];
            out.values[15 + k][l] = mid_rotation[k];
        }
    }
}

/// Solves one task's chains: blocks of [`LANES`] through the lane kernel, the leftover and the
/// irregular lanes one by one. Returns the task's first error.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
fn solve_task<T: IkScalar, const POLE: bool>(chains: &Chains<'_, T>, out: &mut TaskOut<'_, T>) -> Option<IkError> {
    let count = out.reached.len();
    let blocks = count / LANES;
    let sources = [chains.root, chains.mid, chains.end, chains.target, chains.pole.unwrap_or(chains.root)];
    let mut lanes = Lanes { values: [[0.0; LANES]; 24], reached: [false; LANES], regular: [false; LANES] };
    for block in 0..blocks {
        let local0 = block * LANES;
        let chain0 = out.first + local0;
        let mut input = [[[0.0; LANES]; 3]; 5];
        for (k, source) in sources.iter().enumerate().take(if POLE { 5 } else { 4 }) {
            // Widen the block in one vector pass, then de-interleave in f64.
            let mut wide = [0.0f64; 3 * LANES];
            for (w, v) in wide.iter_mut().zip(&source[3 * chain0..3 * (chain0 + LANES)]) {
                *w = v.to_f64();
            }
            for l in 0..LANES {
                for axis in 0..3 {
                    input[k][axis][l] = wide[3 * l + axis];
                }
            }
        }
        solve_lanes::<POLE>(&input, &mut lanes);
        let mid = &mut out.mid[3 * local0..3 * (local0 + LANES)];
        let end = &mut out.end[3 * local0..3 * (local0 + LANES)];
        let root_rotation = &mut out.root_rotation[9 * local0..9 * (local0 + LANES)];
        let mid_rotation = &mut out.mid_rotation[9 * local0..9 * (local0 + LANES)];
        // Convert the whole block first (vectorised), then interleave: converting value by
        // value while interleaving cost more than the solve.
        let mut converted = [[T::from_f64(0.0); LANES]; 24];
        for k in 0..24 {
            for l in 0..LANES {
                converted[k][l] = T::from_f64(lanes.values[k][l]);
            }
        }
        for l in 0..LANES {
            for axis in 0..3 {
                mid[3 * l + axis] = converted[axis][l];
                end[3 * l + axis] = converted[3 + axis][l];
            }
            for k in 0..9 {
                root_rotation[9 * l + k] = converted[6 + k][l];
                mid_rotation[9 * l + k] = converted[15 + k][l];
            }
        }
        out.reached[local0..local0 + LANES].copy_from_slice(&lanes.reached);
        for l in 0..LANES {
            if !lanes.regular[l] {
                match solve_one(chains, chain0 + l) {
                    Ok(solved) => out.store(local0 + l, &solved),
                    Err(error) => return Some(error),
                }
            }
        }
    }
    for local in blocks * LANES..count {
        match solve_one(chains, out.first + local) {
            Ok(solved) => out.store(local, &solved),
            Err(error) => return Some(error),
        }
    }
    None
}

/// Chains solved side by side by the float32 lane kernel: one AVX-512 register of f32.
const LANES_F32: usize = 16;
/// The float32 kernel's margins: lanes closer than these to a degenerate case, where f32
/// rounding is amplified (see [`solve_lanes_f32`]), go to the careful f64 [`solve_chain`].
/// Sine of the angle between the bones, and between the pole offset and the root-target line:
/// a clear margin above the f64 solver's [`STRAIGHT_SINE`], so that both take the same case.
const F32_MIN_BEND_SINE: f32 = 1e-4;
/// `|old_x + axis|^2 = 2 (1 + cos swing)`: swings within ~16 degrees of a half turn.
const F32_MIN_HALF_TURN_GAP: f32 = 0.08;
/// Lengths (bones, root-target and root-pole distances) beyond which f32 products of them could
/// overflow: such chains are solved in f64.
const F32_MAX_LENGTH: f32 = 1e15;
/// Relative distance (of the full length) of the target from the reach limits, and of the
/// pole from the root-target line: inside it the f32 and f64 decisions could differ.
const F32_DECISION_MARGIN: f32 = 1e-4;

type Vec3f = [f32; 3];

#[inline(always)]
fn sub_f32(a: Vec3f, b: Vec3f) -> Vec3f {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
fn add_f32(a: Vec3f, b: Vec3f) -> Vec3f {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
fn scale_f32(a: Vec3f, s: f32) -> Vec3f {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
fn dot_f32(a: Vec3f, b: Vec3f) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross_f32(a: Vec3f, b: Vec3f) -> Vec3f {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
/// `b - a` in f64, where the difference of two f32 values is exact.
#[inline(always)]
fn exact_difference(a: Vec3f, b: Vec3f) -> Vec3 {
    [b[0] as f64 - a[0] as f64, b[1] as f64 - a[1] as f64, b[2] as f64 - a[2] as f64]
}
#[inline(always)]
fn to_f32(v: Vec3) -> Vec3f {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}
#[inline(always)]
fn frame_rotation_f32(old_x: Vec3f, old_z: Vec3f, new_x: Vec3f, new_z: Vec3f) -> [f32; 9] {
    let old_y = cross_f32(old_z, old_x);
    let new_y = cross_f32(new_z, new_x);
    let mut r = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            r[3 * i + j] = new_x[i] * old_x[j] + new_y[i] * old_y[j] + new_z[i] * old_z[j];
        }
    }
    r
}

/// Outputs of the float32 lane kernel, structure-of-arrays like [`Lanes`].
struct LanesF32 {
    values: [[f32; LANES_F32]; 24],
    reached: [bool; LANES_F32],
    regular: [bool; LANES_F32],
}

/// [`solve_lanes`] in f32 for float32 storage: 16 chains per AVX-512 register and f32 square
/// roots and divisions, several times the f64 throughput. Where f32 rounding would be amplified
/// the lane is marked irregular and solved again by [`solve_chain`] in f64:
/// - the triangle (the angle at the root) is ill-conditioned near full stretch or fold, where
///   the sine goes like the square root of the gap; its squared lengths and sine^2 are formed
///   in f64 from the exact f64 differences of the f32 inputs, and targets within
///   [`F32_DECISION_MARGIN`] of a reach limit go to f64 (so `reached` agrees with it too);
/// - the old bend direction, `upper` minus its part along root->end, loses digits as the chain
///   straightens (below [`F32_MIN_BEND_SINE`]);
/// - the smallest swing is ill-conditioned near a half turn (its axis is undefined there);
///   it is the reflection pair through `old_x` and `h = old_x + axis`, whose `1 / |h|^2`
///   computed from `h` itself is accurate to a few f32 ulps, and only the sensitivity of the
///   swing to the rounded directions, ~1/|h|, is left: swings with `|h|^2` below
///   [`F32_MIN_HALF_TURN_GAP`] go to f64.
///
/// What is left is a few dozen dependent f32 operations on unit vectors and lengths: errors of
/// a few f32 ulps (1.2e-7) of the chain's size, see the float32 tests.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
fn solve_lanes_f32<const POLE: bool>(input: &[[[f32; LANES_F32]; 3]; 5], out: &mut LanesF32) {
    for l in 0..LANES_F32 {
        let v = |k: usize| [input[k][0][l], input[k][1][l], input[k][2][l]];
        let (root, mid, end, target, pole) = (v(0), v(1), v(2), v(3), v(4));
        let mut finite_probe = 0.0;
        for point in [root, mid, end, target, pole].iter().take(if POLE { 5 } else { 4 }) {
            finite_probe += (point[0] + point[1] + point[2]) * 0.0;
        }
        // The quantities that cancel -- squared lengths, sine^2 at the root, the bend-plane
        // normal -- come from the exact f64 differences; the rest is f32.
        let upper_exact = exact_difference(root, mid);
        let lower_exact = exact_difference(mid, end);
        let upper_squared = dot(upper_exact, upper_exact);
        let lower_squared = dot(lower_exact, lower_exact);
        let target_squared = dot(exact_difference(root, target), exact_difference(root, target));
        let normal = to_f32(cross(lower_exact, upper_exact));
        let upper_length = (upper_squared as f32).sqrt();
        let lower_length = (lower_squared as f32).sqrt();
        let target_distance = (target_squared as f32).sqrt();
        // (The f32 differences are the exact ones rounded, without converting those.)
        let upper = sub_f32(mid, root);
        let lower = sub_f32(end, mid);
        let inverse_upper = 1.0 / upper_length;
        let inverse_lower = 1.0 / lower_length;
        let upper_dir = scale_f32(upper, inverse_upper);
        let lower_dir = scale_f32(lower, inverse_lower);
        let root_to_end = sub_f32(end, root);
        let root_to_end_length = dot_f32(root_to_end, root_to_end).sqrt();
        let old_x = scale_f32(root_to_end, 1.0 / root_to_end_length);
        // lower x upper is the old bend-plane normal (old_x x old_y); old_y = normal x old_x is
        // perpendicular to old_x to f32 rounding however straight the chain.
        let normal_length = dot_f32(normal, normal).sqrt();
        let old_normal = scale_f32(normal, 1.0 / normal_length);
        let old_y = cross_f32(old_normal, old_x);
        let to_target = sub_f32(target, root);
        let axis = scale_f32(to_target, 1.0 / target_distance);

        let shortest = (upper_length - lower_length).abs();
        let longest = upper_length + lower_length;
        let margin = F32_DECISION_MARGIN * longest;
        let too_far = target_distance >= longest;
        let too_close = target_distance <= shortest;
        let clear_of_limits = (target_distance - longest).abs() > margin && (target_distance - shortest).abs() > margin;
        let reached = !too_far && !too_close;
        let reach = target_distance.max(shortest).min(longest);
        // Law of cosines at the root for a reachable target; 1 - cos^2 as
        // (4 u^2 d^2 - (u^2 + d^2 - l^2)^2) / (4 u^2 d^2) in f64, where it cancels.
        let cosine_numerator = upper_squared + target_squared - lower_squared;
        let sine_numerator = (4.0 * upper_squared * target_squared - cosine_numerator * cosine_numerator).max(0.0);
        let inverse_twice_product = 1.0 / (2.0 * upper_length * target_distance);
        // The lower bone's angle to the axis by the same law at the end joint, rather than
        // (end - mid) / lower, which loses digits when the lower bone is much the shorter.
        let end_cosine_numerator = target_squared + lower_squared - upper_squared;
        let inverse_twice_end_product = inverse_twice_product * upper_length * inverse_lower;
        let sine = (sine_numerator as f32).sqrt();
        let (cos_root, sin_root, cos_end, sin_end) = if reached {
            (
                (cosine_numerator as f32 * inverse_twice_product).clamp(-1.0, 1.0),
                sine * inverse_twice_product,
                (end_cosine_numerator as f32 * inverse_twice_end_product).clamp(-1.0, 1.0),
                sine * inverse_twice_end_product,
            )
        } else if too_far {
            (1.0, 0.0, 1.0, 0.0) // stretched
        } else if upper_length >= lower_length {
            (1.0, 0.0, -1.0, 0.0) // folded, the upper bone along the axis
        } else {
            (-1.0, 0.0, 1.0, 0.0) // folded, the upper bone pointing back past the root
        };

        let (bend, bend_ok) = if POLE {
            // The pole's side of the axis from the normal to_target x offset, formed in f64
            // like the bend-plane normal: offset minus its part along the (rounded) axis would
            // lose digits as the pole nears the root-target line.
            let offset_exact = exact_difference(root, pole);
            let pole_normal = to_f32(cross(exact_difference(root, target), offset_exact));
            let pole_normal_length = dot_f32(pole_normal, pole_normal).sqrt();
            let bend = cross_f32(scale_f32(pole_normal, 1.0 / pole_normal_length), axis);
            // |pole_normal| / |to_target| is the pole's distance from the root-target line.
            let across_length = pole_normal_length / target_distance;
            let offset_length = (dot(offset_exact, offset_exact) as f32).sqrt();
            (
                bend,
                across_length > F32_MIN_BEND_SINE * offset_length && across_length > margin && offset_length <= F32_MAX_LENGTH,
            )
        } else {
            // Reflect through the plane normal to old_x (which leaves old_y alone), then through
            // the one normal to h = old_x + axis: the smallest rotation old_x -> axis.
            let h = add_f32(old_x, axis);
            let h_squared = dot_f32(h, h);
            (sub_f32(old_y, scale_f32(h, 2.0 * dot_f32(axis, old_y) / h_squared)), h_squared > F32_MIN_HALF_TURN_GAP)
        };
        let new_upper_dir = add_f32(scale_f32(axis, cos_root), scale_f32(bend, sin_root));
        let mid_offset = scale_f32(new_upper_dir, upper_length);
        let end_offset = scale_f32(axis, reach);
        let new_mid = add_f32(root, mid_offset);
        // A reached end is the target itself, not the target rebuilt from its direction.
        let new_end = if reached { target } else { add_f32(root, end_offset) };
        let new_lower_dir = sub_f32(scale_f32(axis, cos_end), scale_f32(bend, sin_end));
        let new_normal = cross_f32(axis, bend);
        let root_rotation = frame_rotation_f32(upper_dir, old_normal, new_upper_dir, new_normal);
        let mid_rotation = frame_rotation_f32(lower_dir, old_normal, new_lower_dir, new_normal);
        let min_length = MIN_BONE_LENGTH as f32;
        out.regular[l] = finite_probe == 0.0
            && upper_length >= min_length
            && lower_length >= min_length
            && root_to_end_length >= min_length
            && target_distance >= min_length
            && upper_length.max(lower_length).max(target_distance) <= F32_MAX_LENGTH
            && normal_length > F32_MIN_BEND_SINE * upper_length * lower_length
            && clear_of_limits
            && bend_ok;
        out.reached[l] = reached;
        for k in 0..3 {
            out.values[k][l] = new_mid[k];
            out.values[3 + k][l] = new_end[k];
        }
        for k in 0..9 {
            out.values[6 + k][l] = root_rotation[k];
            out.values[15 + k][l] = mid_rotation[k];
        }
    }
}

/// `[x0, y0, z0, x1, ...]` (48 values) as three 16-lane columns.
#[inline(always)]
fn deinterleave3(values: &[f32]) -> [[f32; LANES_F32]; 3] {
    let values: &[f32; 3 * LANES_F32] = values.try_into().expect("a block of 16 points");
    let mut columns = [[0.0; LANES_F32]; 3];
    for l in 0..LANES_F32 {
        for axis in 0..3 {
            columns[axis][l] = values[3 * l + axis];
        }
    }
    columns
}

/// Three 16-lane columns interleaved into `out` (48 values), written in one pass.
#[inline(always)]
fn interleave3(columns: &[[f32; LANES_F32]; 3], out: &mut [f32]) {
    let out: &mut [f32; 3 * LANES_F32] = out.try_into().expect("a block of 16 points");
    for l in 0..LANES_F32 {
        for axis in 0..3 {
            out[3 * l + axis] = columns[axis][l];
        }
    }
}

/// Nine 16-lane columns (row-major 3x3 entries) interleaved into `out` (144 values) as two
/// rounds of [`interleave3`]: entry `3 i + c` of chain `l` goes to `9 l + 3 i + c`, i.e. the
/// columns `c, 3 + c, 6 + c` interleave into `u_c[3 l + i]`, and the `u_c` interleave again.
/// Written directly as a stride-9 loop, LLVM makes it 18 scatters, slower than the solve.
#[inline(always)]
fn interleave9(columns: &[[f32; LANES_F32]], out: &mut [f32]) {
    let mut rows = [[0.0; 3 * LANES_F32]; 3];
    for (c, row) in rows.iter_mut().enumerate() {
        interleave3(&[columns[c], columns[3 + c], columns[6 + c]], row);
    }
    for (chunk, out_chunk) in out.chunks_exact_mut(3 * LANES_F32).enumerate() {
        let part = |c: usize| -> [f32; LANES_F32] { rows[c][LANES_F32 * chunk..LANES_F32 * (chunk + 1)].try_into().unwrap() };
        interleave3(&[part(0), part(1), part(2)], out_chunk);
    }
}

/// The lane values' interleave into the outputs with AVX-512 two-source permutes: the generic
/// loops above compile to stack round trips that stall store forwarding.
#[cfg(target_arch = "x86_64")]
mod interleave_avx512 {
    use super::LANES_F32;
    use std::arch::x86_64::*;

    /// Permute indices for output vector `j` of a stride-3 interleave of `a, b, c`: first
    /// `a`/`b` (16 + lane picks `b`; the `c` slots are filled next), then `c` into its slots.
    const fn stride3_indices(j: usize) -> [[i32; 16]; 2] {
        let mut indices = [[0; 16]; 2];
        let mut i = 0;
        while i < 16 {
            let position = 16 * j + i;
            let lane = (position / 3) as i32;
            indices[0][i] = if position % 3 == 1 { 16 + lane } else { lane };
            indices[1][i] = if position % 3 == 2 { 16 + lane } else { i as i32 };
            i += 1;
        }
        indices
    }
    const STRIDE3: [[[i32; 16]; 2]; 3] = [stride3_indices(0), stride3_indices(1), stride3_indices(2)];

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn interleave3(a: __m512, b: __m512, c: __m512) -> [__m512; 3] {
        // (No closures here: they would not inherit the target features and stay calls.)
        let mut out = [a; 3];
        for (j, vector) in out.iter_mut().enumerate() {
            // SAFETY: the index arrays are 16 i32s, one unaligned 512-bit load each.
            let (first, second) = unsafe {
                (_mm512_loadu_epi32(STRIDE3[j][0].as_ptr()), _mm512_loadu_epi32(STRIDE3[j][1].as_ptr()))
            };
            *vector = _mm512_permutex2var_ps(_mm512_permutex2var_ps(a, first, b), second, c);
        }
        out
    }

    /// Writes `vectors` to `out` (16 values each).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn store(vectors: &[__m512], out: &mut [f32]) {
        assert_eq!(out.len(), 16 * vectors.len());
        for (k, vector) in vectors.iter().enumerate() {
            // SAFETY: `out` holds 16 values per vector (checked above).
            unsafe { _mm512_storeu_ps(out.as_mut_ptr().add(16 * k), *vector) };
        }
    }

    /// One block's lane values (`[mid xyz, end xyz, root rotation 9, mid rotation 9]`, 16 lanes
    /// each) interleaved into the block's outputs. A 3x3 rotation is two rounds of the stride-3
    /// interleave: entry `3 i + c` of chain `l` goes to `9 l + 3 i + c`, so the entries
    /// `c, 3 + c, 6 + c` interleave into `u_c[3 l + i]`, and `u_0, u_1, u_2` interleave again.
    #[target_feature(enable = "avx512f")]
    pub(super) fn store_block(
        values: &[[f32; LANES_F32]; 24],
        mid: &mut [f32],
        end: &mut [f32],
        root_rotation: &mut [f32],
        mid_rotation: &mut [f32],
    ) {
        let mut v = [_mm512_setzero_ps(); 24];
        for (vector, row) in v.iter_mut().zip(values) {
            // SAFETY: each row is 16 f32s, one unaligned 512-bit load.
            *vector = unsafe { _mm512_loadu_ps(row.as_ptr()) };
        }
        store(&interleave3(v[0], v[1], v[2]), mid);
        store(&interleave3(v[3], v[4], v[5]), end);
        for (first, out) in [(6, root_rotation), (15, mid_rotation)] {
            let mut u = [[v[0]; 3]; 3];
            for (c, u_c) in u.iter_mut().enumerate() {
                *u_c = interleave3(v[first + c], v[first + 3 + c], v[first + 6 + c]);
            }
            for m in 0..3 {
                store(&interleave3(u[0][m], u[1][m], u[2][m]), &mut out[48 * m..48 * (m + 1)]);
            }
        }
    }
}

/// Solves the chains `pending` (at most [`LANES`], increasing) with the f64 lane kernel, its
/// irregular lanes with [`solve_chain`], into `out`. Returns the first error.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
fn solve_in_f64_lanes<const POLE: bool>(chains: &Chains<'_, f32>, out: &mut TaskOut<'_, f32>, pending: &[usize]) -> Option<IkError> {
    let sources = [chains.root, chains.mid, chains.end, chains.target, chains.pole.unwrap_or(chains.root)];
    let mut input = [[[0.0; LANES]; 3]; 5];
    for l in 0..LANES {
        // Unused lanes repeat the first chain.
        let chain = pending[if l < pending.len() { l } else { 0 }];
        for k in 0..if POLE { 5 } else { 4 } {
            let point = read3(sources[k], chain);
            for axis in 0..3 {
                input[k][axis][l] = point[axis];
            }
        }
    }
    let mut lanes = Lanes { values: [[0.0; LANES]; 24], reached: [false; LANES], regular: [false; LANES] };
    solve_lanes::<POLE>(&input, &mut lanes);
    for (l, &chain) in pending.iter().enumerate() {
        let solved = if lanes.regular[l] {
            let value = |k: usize| lanes.values[k][l];
            SolvedChain {
                mid: [value(0), value(1), value(2)],
                end: [value(3), value(4), value(5)],
                root_rotation: std::array::from_fn(|k| value(6 + k)),
                mid_rotation: std::array::from_fn(|k| value(15 + k)),
                reached: lanes.reached[l],
            }
        } else {
            match solve_one(chains, chain) {
                Ok(solved) => solved,
                Err(error) => return Some(error),
            }
        };
        out.store(chain - out.first, &solved);
    }
    None
}

/// How a block's lane values are interleaved into its outputs. A value of a type that uses
/// CPU features beyond the baseline is a proof that the CPU has them: only feature detection
/// makes one (see [`Avx512`]), so holding one is what makes calling its method sound.
trait BlockStore: Copy {
    fn store_block(
        self,
        values: &[[f32; LANES_F32]; 24],
        mid: &mut [f32],
        end: &mut [f32],
        root_rotation: &mut [f32],
        mid_rotation: &mut [f32],
    );
}

/// The interleave by plain loops, for any CPU.
#[derive(Clone, Copy)]
struct PortableStore;

impl BlockStore for PortableStore {
    #[inline(always)]
    fn store_block(
        self,
        values: &[[f32; LANES_F32]; 24],
        mid: &mut [f32],
        end: &mut [f32],
        root_rotation: &mut [f32],
        mid_rotation: &mut [f32],
    ) {
        let [mid_x, mid_y, mid_z, end_x, end_y, end_z, rotations @ ..] = values;
        interleave3(&[*mid_x, *mid_y, *mid_z], mid);
        interleave3(&[*end_x, *end_y, *end_z], end);
        interleave9(&rotations[..9], root_rotation);
        interleave9(&rotations[9..], mid_rotation);
    }
}

/// A token that this CPU has AVX-512F (see [`interleave_avx512::store_block`]). Its field is
/// private, so no code outside [`Avx512::detect`] can make one.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx512 {
    _detected: (),
}

#[cfg(target_arch = "x86_64")]
impl Avx512 {
    fn detect() -> Option<Self> {
        is_x86_feature_detected!("avx512f").then_some(Avx512 { _detected: () })
    }
}

#[cfg(target_arch = "x86_64")]
impl BlockStore for Avx512 {
    #[inline(always)]
    fn store_block(
        self,
        values: &[[f32; LANES_F32]; 24],
        mid: &mut [f32],
        end: &mut [f32],
        root_rotation: &mut [f32],
        mid_rotation: &mut [f32],
    ) {
        // SAFETY: `self` exists only where `Avx512::detect` found AVX-512F on this CPU.
        unsafe { interleave_avx512::store_block(values, mid, end, root_rotation, mid_rotation) };
    }
}

/// [`solve_task`] for float32 storage, through [`solve_lanes_f32`]; the lane values are
/// interleaved straight into the outputs.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane indices are the point: they become vector lanes
fn solve_task_f32<const POLE: bool, S: BlockStore>(chains: &Chains<'_, f32>, out: &mut TaskOut<'_, f32>, store: S) -> Option<IkError> {
    let count = out.reached.len();
    let blocks = count / LANES_F32;
    let sources = [chains.root, chains.mid, chains.end, chains.target, chains.pole.unwrap_or(chains.root)];
    let mut lanes = LanesF32 { values: [[0.0; LANES_F32]; 24], reached: [false; LANES_F32], regular: [false; LANES_F32] };
    // Chains the f32 kernel handed back (a few percent), solved 8 at a time by the f64 kernel:
    // one at a time by solve_chain they cost half as much as all the others together. Errors
    // still come out lowest chain first: only the f64 pass finds them, and it goes in order.
    let mut pending = [0usize; LANES];
    let mut pending_count = 0;
    for block in 0..blocks {
        let local0 = block * LANES_F32;
        let chain0 = out.first + local0;
        let mut input = [[[0.0; LANES_F32]; 3]; 5];
        for k in 0..if POLE { 5 } else { 4 } {
            input[k] = deinterleave3(&sources[k][3 * chain0..3 * (chain0 + LANES_F32)]);
        }
        solve_lanes_f32::<POLE>(&input, &mut lanes);
        let mid = &mut out.mid[3 * local0..3 * (local0 + LANES_F32)];
        let end = &mut out.end[3 * local0..3 * (local0 + LANES_F32)];
        let root_rotation = &mut out.root_rotation[9 * local0..9 * (local0 + LANES_F32)];
        let mid_rotation = &mut out.mid_rotation[9 * local0..9 * (local0 + LANES_F32)];
        store.store_block(&lanes.values, mid, end, root_rotation, mid_rotation);
        out.reached[local0..local0 + LANES_F32].copy_from_slice(&lanes.reached);
        for l in 0..LANES_F32 {
            if !lanes.regular[l] {
                pending[pending_count] = chain0 + l;
                pending_count += 1;
                if pending_count == LANES {
                    if let Some(error) = solve_in_f64_lanes::<POLE>(chains, out, &pending) {
                        return Some(error);
                    }
                    pending_count = 0;
                }
            }
        }
    }
    if pending_count > 0 {
        if let Some(error) = solve_in_f64_lanes::<POLE>(chains, out, &pending[..pending_count]) {
            return Some(error);
        }
    }
    for local in blocks * LANES_F32..count {
        match solve_one(chains, out.first + local) {
            Ok(solved) => out.store(local, &solved),
            Err(error) => return Some(error),
        }
    }
    None
}

/// [`solve_task`] compiled for the best vector unit this CPU has (checked at run time, so one
/// binary runs everywhere).
fn solve_task_dispatch<T: IkScalar>(chains: &Chains<'_, T>, out: &mut TaskOut<'_, T>) -> Option<IkError> {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
        unsafe fn avx512<T: IkScalar, const POLE: bool>(c: &Chains<'_, T>, o: &mut TaskOut<'_, T>, store: Avx512) -> Option<IkError> {
            solve_task_for_storage::<T, POLE, Avx512>(c, o, store)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<T: IkScalar, const POLE: bool>(c: &Chains<'_, T>, o: &mut TaskOut<'_, T>) -> Option<IkError> {
            solve_task_for_storage::<T, POLE, PortableStore>(c, o, PortableStore)
        }
        let has_pole = chains.pole.is_some();
        // SAFETY: each variant runs only on a CPU that reports the features it was built for.
        unsafe {
            if let (Some(store), true, true) = (Avx512::detect(), is_x86_feature_detected!("avx512vl"), is_x86_feature_detected!("avx512dq")) {
                return if has_pole { avx512::<T, true>(chains, out, store) } else { avx512::<T, false>(chains, out, store) };
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return if has_pole { avx2::<T, true>(chains, out) } else { avx2::<T, false>(chains, out) };
            }
        }
    }
    if chains.pole.is_some() {
        solve_task_for_storage::<T, true, PortableStore>(chains, out, PortableStore)
    } else {
        solve_task_for_storage::<T, false, PortableStore>(chains, out, PortableStore)
    }
}

/// The float32 lane kernel for float32 storage, the f64 one otherwise.
#[inline(always)]
fn solve_task_for_storage<T: IkScalar, const POLE: bool, S: BlockStore>(chains: &Chains<'_, T>, out: &mut TaskOut<'_, T>, store: S) -> Option<IkError> {
    let single_chains = (T::as_f32(chains.root), T::as_f32(chains.mid), T::as_f32(chains.end), T::as_f32(chains.target));
    if let (Some(root), Some(mid), Some(end), Some(target)) = single_chains {
        let single = Chains { root, mid, end, target, pole: chains.pole.and_then(T::as_f32) };
        let single_out = (
            T::as_f32_mut(out.mid),
            T::as_f32_mut(out.end),
            T::as_f32_mut(out.root_rotation),
            T::as_f32_mut(out.mid_rotation),
        );
        if let (Some(mid), Some(end), Some(root_rotation), Some(mid_rotation)) = single_out {
            let mut single_out = TaskOut { first: out.first, mid, end, root_rotation, mid_rotation, reached: out.reached };
            return solve_task_f32::<POLE, S>(&single, &mut single_out, store);
        }
    }
    solve_task::<T, POLE>(chains, out)
}

/// Solves every chain into `out`, in parallel. On failure `out` is partly written and the
/// error names the lowest-numbered chain that failed.
pub fn two_bone_ik_into<T: IkScalar>(chains: Chains<'_, T>, out: SolutionMut<'_, T>) -> Result<(), IkError> {
    let n = check_lengths(&chains, &out)?;
    if n == 0 {
        return Ok(());
    }
    let first_error = out
        .mid
        .par_chunks_mut(3 * CHAINS_PER_TASK)
        .zip(out.end.par_chunks_mut(3 * CHAINS_PER_TASK))
        .zip(out.root_rotation.par_chunks_mut(9 * CHAINS_PER_TASK))
        .zip(out.mid_rotation.par_chunks_mut(9 * CHAINS_PER_TASK))
        .zip(out.reached.par_chunks_mut(CHAINS_PER_TASK))
        .enumerate()
        .filter_map(|(task, ((((mid, end), root_rotation), mid_rotation), reached))| {
            let mut task_out = TaskOut { first: task * CHAINS_PER_TASK, mid, end, root_rotation, mid_rotation, reached };
            solve_task_dispatch(&chains, &mut task_out)
        })
        .min_by_key(IkError::chain);
    match first_error {
        Some(error) => Err(error),
        None => Ok(()),
    }
}

/// Solves every chain and returns owned arrays (see [`two_bone_ik_into`]).
pub fn two_bone_ik<T: IkScalar + Default>(chains: Chains<'_, T>) -> Result<TwoBoneIk<T>, IkError> {
    let n = chains.root.len() / 3;
    let mut solution = TwoBoneIk {
        mid: vec![T::default(); 3 * n],
        end: vec![T::default(); 3 * n],
        root_rotation: vec![T::default(); 9 * n],
        mid_rotation: vec![T::default(); 9 * n],
        reached: vec![false; n],
    };
    two_bone_ik_into(
        chains,
        SolutionMut {
            mid: &mut solution.mid,
            end: &mut solution.end,
            root_rotation: &mut solution.root_rotation,
            mid_rotation: &mut solution.mid_rotation,
            reached: &mut solution.reached,
        },
    )?;
    Ok(solution)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(r: &[f64], v: Vec3) -> Vec3 {
        [
            r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
            r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
            r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
        ]
    }

    fn close(a: Vec3, b: Vec3, tolerance: f64) -> bool {
        norm(sub(a, b)) <= tolerance
    }

    fn assert_rotation(r: &[f64]) {
        let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
            + r[2] * (r[3] * r[7] - r[4] * r[6]);
        assert!((det - 1.0).abs() < 1e-12, "det {det}");
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[3 * i + k] * r[3 * j + k]).sum();
                assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    /// Checks the invariants every solution must satisfy, by running the answer back through
    /// the chain: rotated old bones rebuild the new joints.
    fn check(root: Vec3, mid: Vec3, end: Vec3, s: &SolvedChain) {
        assert_rotation(&s.root_rotation);
        assert_rotation(&s.mid_rotation);
        let rebuilt_mid = add(root, apply(&s.root_rotation, sub(mid, root)));
        let rebuilt_end = add(rebuilt_mid, apply(&s.mid_rotation, sub(end, mid)));
        assert!(close(rebuilt_mid, s.mid, 1e-12), "{rebuilt_mid:?} vs {:?}", s.mid);
        assert!(close(rebuilt_end, s.end, 1e-12), "{rebuilt_end:?} vs {:?}", s.end);
        assert!((norm(sub(s.mid, root)) - norm(sub(mid, root))).abs() < 1e-12);
        assert!((norm(sub(s.end, s.mid)) - norm(sub(end, mid))).abs() < 1e-12);
    }

    const ROOT: Vec3 = [0.0, 0.0, 1.0];
    const MID: Vec3 = [0.05, 0.0, 0.55]; // knee bent forwards (+x)
    const END: Vec3 = [0.0, 0.0, 0.1];

    #[test]
    fn reachable_target_is_reached_in_the_old_bend_plane() {
        let target = [0.1, 0.0, 0.3];
        let s = solve_chain(0, ROOT, MID, END, target, None).unwrap();
        check(ROOT, MID, END, &s);
        assert!(s.reached);
        assert!(close(s.end, target, 1e-12));
        assert!(s.mid[1].abs() < 1e-12, "the mid joint left the x-z bend plane: {:?}", s.mid);
        // the knee still bends forwards of the root-target line
        let axis = unit(sub(target, ROOT));
        let side = cross(axis, sub(s.mid, ROOT))[1];
        let old_side = cross(unit(sub(END, ROOT)), sub(MID, ROOT))[1];
        assert!(side * old_side > 0.0);
    }

    #[test]
    fn middle_rotation_relative_to_root_is_a_hinge_about_the_bend_normal() {
        let s = solve_chain(0, ROOT, MID, END, [0.3, 0.2, 0.4], None).unwrap();
        check(ROOT, MID, END, &s);
        let old_normal = unit(cross(sub(MID, ROOT), sub(END, MID)));
        // R_root^T R_mid applied to the old normal must give the old normal back
        let through_mid = apply(&s.mid_rotation, old_normal);
        let r = &s.root_rotation;
        let back = [
            r[0] * through_mid[0] + r[3] * through_mid[1] + r[6] * through_mid[2],
            r[1] * through_mid[0] + r[4] * through_mid[1] + r[7] * through_mid[2],
            r[2] * through_mid[0] + r[5] * through_mid[1] + r[8] * through_mid[2],
        ];
        assert!(close(back, old_normal, 1e-12));
    }

    #[test]
    fn far_target_gives_stretched_chain_pointing_at_it() {
        let target = [2.0, 1.0, -3.0];
        let s = solve_chain(0, ROOT, MID, END, target, None).unwrap();
        check(ROOT, MID, END, &s);
        assert!(!s.reached);
        let full = norm(sub(MID, ROOT)) + norm(sub(END, MID));
        let axis = unit(sub(target, ROOT));
        assert!(close(s.end, add(ROOT, scale(axis, full)), 1e-12));
        assert!(norm(cross(unit(sub(s.mid, ROOT)), axis)) < 1e-9, "mid is not on the line");
    }

    #[test]
    fn too_close_target_gives_folded_chain() {
        let root = [0.0; 3];
        let mid = [0.0, 0.3, 0.0];
        let end = [0.1, 0.3, 0.0];
        let target = [0.1, 0.05, 0.0];
        let s = solve_chain(0, root, mid, end, target, None).unwrap();
        check(root, mid, end, &s);
        assert!(!s.reached);
        assert!((norm(s.end) - 0.2).abs() < 1e-12);
        assert!(close(s.end, scale(unit(target), 0.2), 1e-12));
    }

    #[test]
    fn pole_chooses_the_bend_direction() {
        let pole = [0.0, 1.0, 0.6]; // bend the knee sideways (+y)
        let target = [0.0, 0.0, 0.3];
        let s = solve_chain(0, ROOT, MID, END, target, Some(pole)).unwrap();
        check(ROOT, MID, END, &s);
        assert!(s.reached && close(s.end, target, 1e-12));
        assert!(s.mid[0].abs() < 1e-12 && s.mid[1] > 0.0, "{:?}", s.mid);
    }

    #[test]
    fn straight_chain_without_pole_and_a_bend_needed_is_an_error() {
        let straight_mid = [0.0, 0.0, 0.55];
        let err = solve_chain(7, ROOT, straight_mid, END, [0.0, 0.0, 0.5], None).unwrap_err();
        assert_eq!(err, IkError::UndefinedBendPlane { chain: 7 });
        // ... but fine with a pole, or when no bend is needed
        let s = solve_chain(7, ROOT, straight_mid, END, [0.0, 0.0, 0.5], Some([1.0, 0.0, 0.7])).unwrap();
        check(ROOT, straight_mid, END, &s);
        assert!(s.reached && s.mid[0] > 0.0);
        let s = solve_chain(7, ROOT, straight_mid, END, [5.0, 0.0, 1.0], None).unwrap();
        check(ROOT, straight_mid, END, &s);
        assert!(!s.reached);
    }

    #[test]
    fn target_behind_keeps_the_bend_plane() {
        // target straight behind the root-end line: the smallest swing is a half turn
        let target = [0.0, 0.0, 1.6];
        let s = solve_chain(0, ROOT, MID, END, target, None).unwrap();
        check(ROOT, MID, END, &s);
        assert!(s.reached && close(s.end, target, 1e-12));
        assert!(s.mid[1].abs() < 1e-12);
    }

    #[test]
    fn bad_chains_are_named() {
        assert_eq!(
            solve_chain(3, ROOT, ROOT, END, END, None).unwrap_err(),
            IkError::ZeroLengthBone { chain: 3, bone: Bone::Upper }
        );
        assert_eq!(
            solve_chain(3, ROOT, MID, MID, END, None).unwrap_err(),
            IkError::ZeroLengthBone { chain: 3, bone: Bone::Lower }
        );
        assert_eq!(
            solve_chain(2, ROOT, MID, END, [f64::NAN, 0.0, 0.0], None).unwrap_err(),
            IkError::NonFinite { chain: 2 }
        );
        assert_eq!(
            solve_chain(2, ROOT, MID, END, END, Some([0.0, f64::INFINITY, 0.0])).unwrap_err(),
            IkError::NonFinite { chain: 2 }
        );
    }

    /// The float32 lane kernel against the f64 one-chain solver on the same (f32) chains.
    /// Bound: f32 rounding (eps = 1.2e-7) of the dozen-odd dependent operations after the
    /// exact f64 differences, a few eps each, times at most 1/|old_x + axis| < 3.6 where the
    /// swing nears its cut-off: 16 eps for unit-length rotation entries and 16 eps times the
    /// chain's size (|root| + both bones) for positions.
    fn assert_f32_matches_f64(chains: &[[Vec3; 5]], with_pole: bool) {
        let columns: Vec<Vec<f32>> =
            (0..5).map(|k| chains.iter().flat_map(|c| c[k].map(|v| v as f32)).collect()).collect();
        let single = two_bone_ik(Chains {
            root: &columns[0],
            mid: &columns[1],
            end: &columns[2],
            target: &columns[3],
            pole: with_pole.then_some(&columns[4][..]),
        })
        .unwrap();
        let eps = f32::EPSILON as f64;
        for (i, chain) in chains.iter().enumerate() {
            let [root, mid, end, target, pole] = [0, 1, 2, 3, 4].map(|k| read3(&columns[k], i));
            let s = solve_chain(i, root, mid, end, target, with_pole.then_some(pole)).unwrap();
            let size = norm(root).max(norm(target)) + norm(sub(mid, root)) + norm(sub(end, mid));
            let worst = |got: &[f32], want: &[f64]| got.iter().zip(want).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
            let position_error = worst(&single.mid[3 * i..3 * i + 3], &s.mid).max(worst(&single.end[3 * i..3 * i + 3], &s.end));
            let rotation_error = worst(&single.root_rotation[9 * i..9 * i + 9], &s.root_rotation)
                .max(worst(&single.mid_rotation[9 * i..9 * i + 9], &s.mid_rotation));
            assert!(position_error <= 16.0 * eps * size, "chain {i}: positions off by {position_error:e} ({chain:?})");
            assert!(rotation_error <= 16.0 * eps, "chain {i}: rotations off by {rotation_error:e} ({chain:?})");
            assert_eq!(single.reached[i], s.reached, "chain {i}: reached differs ({chain:?})");
        }
    }

    fn random_generator(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    #[test]
    fn float32_kernel_matches_the_f64_solver_on_random_chains() {
        let mut next = random_generator(7);
        let mut point = |scale: f64| [next() * scale, next() * scale, next() * scale];
        let chains: Vec<[Vec3; 5]> = (0..50_000)
            .map(|_| {
                let root = point(2.0);
                let mid = add(root, point(0.6));
                let end = add(mid, point(0.6));
                [root, mid, end, add(root, point(0.8)), add(root, point(1.0))]
            })
            .collect();
        assert_f32_matches_f64(&chains, false);
        assert_f32_matches_f64(&chains, true);
    }

    #[test]
    fn float32_kernel_hands_near_degenerate_chains_to_f64() {
        let mut next = random_generator(11);
        let mut chains = vec![];
        for i in 0..4000 {
            let root = [next(), next(), next()];
            let upper = scale(unit([next(), next(), next()]), 0.2 + 0.3 * next().abs());
            let kink = [next(), next(), next()];
            let lower_length = 0.2 + 0.3 * next().abs();
            // bend sines from 1e-1 down to 1e-5, past the f32 kernel's cut-off: nearly straight
            // chains (and nearly folded ones); still bent enough for f64 (1e-6)
            let bend = 10f64.powi(-1 - i % 5);
            let along = if i % 2 == 0 { 1.0 } else { -1.0 };
            let lower = scale(unit(add(scale(unit(upper), along), scale(unit(perpendicular(kink, unit(upper))), bend))), lower_length);
            let mid = add(root, upper);
            let end = add(mid, lower);
            let old_x = unit(sub(end, root));
            let longest = norm(upper) + lower_length;
            let shortest = (norm(upper) - lower_length).abs();
            let direction = unit([next(), next(), next()]);
            let target = match i % 5 {
                // targets at and around the reach limits
                0 => add(root, scale(direction, longest * (1.0 + 1e-6 * next()))),
                1 => add(root, scale(direction, shortest * (1.0 + 1e-6 * next()))),
                2 => add(root, scale(direction, longest * (1.0 - 1e-3 * next().abs()))),
                // swings near a half turn: the target nearly behind the chain
                _ => add(root, scale(unit(add(scale(old_x, -1.0), scale(direction, 0.5 * next().abs().powi(3)))), 0.5 * longest)),
            };
            // poles near the root-target line
            let pole = add(root, add(scale(unit(sub(target, root)), next()), scale(direction, 1e-4 * next().powi(2))));
            chains.push([root, mid, end, target, pole]);
        }
        // tiny bones, one much shorter than the other
        for i in 0..500 {
            let root = [next(), next(), next()];
            let mid = add(root, scale(unit([next(), next(), next()]), 1e-3 * (1 + i % 3) as f64));
            let end = add(mid, scale(unit([next(), next(), next()]), 0.3));
            chains.push([root, mid, end, add(root, [next() * 0.3, next() * 0.3, next() * 0.3]), add(root, [next(), next(), next()])]);
        }
        assert_f32_matches_f64(&chains, false);
        assert_f32_matches_f64(&chains, true);
        // straight chains (bend sine 0 to 1e-6: no bend plane of their own) take the pole's
        for (i, chain) in chains.iter_mut().enumerate().take(1000) {
            let [root, mid, end, ..] = *chain;
            let straight = scale(unit(sub(mid, root)), norm(sub(end, mid)) * if i % 2 == 0 { 1.0 } else { -1.0 });
            chain[2] = add(add(mid, straight), scale([next(), next(), next()], 1e-7 * (i % 11) as f64));
            chain[4] = add(root, [next(), next(), next()]);
        }
        assert_f32_matches_f64(&chains[..1000], true);
    }

    #[test]
    fn float32_path_without_avx512_gives_the_same_answers() {
        let mut next = random_generator(17);
        let columns: Vec<Vec<f32>> = (0..5).map(|_| (0..3 * 5000).map(|_| next() as f32).collect()).collect();
        for pole in [None, Some(&columns[4][..])] {
            let chains = Chains { root: &columns[0], mid: &columns[1], end: &columns[2], target: &columns[3], pole };
            let dispatched = two_bone_ik(chains).unwrap();
            let n = 5000;
            let (mut mid, mut end, mut root_rotation, mut mid_rotation) = (vec![0.0; 3 * n], vec![0.0; 3 * n], vec![0.0; 9 * n], vec![0.0; 9 * n]);
            let mut reached = vec![false; n];
            let mut out = TaskOut { first: 0, mid: &mut mid, end: &mut end, root_rotation: &mut root_rotation, mid_rotation: &mut mid_rotation, reached: &mut reached };
            let error = if pole.is_some() {
                solve_task_for_storage::<f32, true, PortableStore>(&chains, &mut out, PortableStore)
            } else {
                solve_task_for_storage::<f32, false, PortableStore>(&chains, &mut out, PortableStore)
            };
            assert!(error.is_none());
            assert_eq!((mid, end, reached), (dispatched.mid, dispatched.end, dispatched.reached));
            assert_eq!((root_rotation, mid_rotation), (dispatched.root_rotation, dispatched.mid_rotation));
        }
    }

    #[test]
    fn block_interleave_writes_rows_in_chain_order() {
        let values: [[f32; LANES_F32]; 24] = std::array::from_fn(|k| std::array::from_fn(|l| (100 * k + l) as f32));
        fn check<S: BlockStore>(values: &[[f32; LANES_F32]; 24], store: S, avx512: bool) {
            let (mut mid, mut end) = ([0.0; 48], [0.0; 48]);
            let (mut root_rotation, mut mid_rotation) = ([0.0; 144], [0.0; 144]);
            store.store_block(values, &mut mid, &mut end, &mut root_rotation, &mut mid_rotation);
            for l in 0..LANES_F32 {
                for axis in 0..3 {
                    assert_eq!(mid[3 * l + axis], values[axis][l]);
                    assert_eq!(end[3 * l + axis], values[3 + axis][l]);
                }
                for k in 0..9 {
                    assert_eq!(root_rotation[9 * l + k], values[6 + k][l], "avx512 {avx512}, chain {l}, entry {k}");
                    assert_eq!(mid_rotation[9 * l + k], values[15 + k][l]);
                }
            }
        }
        check(&values, PortableStore, false); // the generic path other CPUs take
        #[cfg(target_arch = "x86_64")]
        if let Some(store) = Avx512::detect() {
            check(&values, store, true);
        }
    }

    #[test]
    fn float32_kernel_hands_chains_with_huge_lengths_to_f64() {
        // valid f32 input whose squares would overflow f32: far targets, far poles, long bones
        let mut next = random_generator(13);
        let chains: Vec<[Vec3; 5]> = (0..64)
            .map(|i| {
                let huge = 10f64.powi(16 + (i % 4) * 3);
                let root = [next(), next(), next()];
                let bone = if i % 8 == 7 { huge } else { 0.4 };
                let mid = add(root, scale([next(), next(), next()], bone));
                let end = add(mid, scale([next(), next(), next()], bone));
                let target = add(root, scale([next(), next(), next()], if i % 2 == 0 { huge } else { 0.5 }));
                let pole = add(root, scale([next(), next(), next()], if i % 4 == 1 { huge } else { 1.0 }));
                [root, mid, end, target, pole]
            })
            .collect();
        assert_f32_matches_f64(&chains, false);
        assert_f32_matches_f64(&chains, true);
    }

    #[test]
    fn batch_matches_single_chains_and_reports_the_first_bad_chain() {
        let n = 20_000;
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut arrays = [vec![], vec![], vec![], vec![]];
        for _ in 0..n {
            for (k, array) in arrays.iter_mut().enumerate() {
                for axis in 0..3 {
                    array.push(next() + if k == 1 && axis == 0 { 0.5 } else { 0.0 });
                }
            }
        }
        let chains = Chains { root: &arrays[0], mid: &arrays[1], end: &arrays[2], target: &arrays[3], pole: None };
        let solution = two_bone_ik(chains).unwrap();
        for i in (0..n).step_by(997) {
            let s = solve_chain(i, read3(&arrays[0], i), read3(&arrays[1], i), read3(&arrays[2], i), read3(&arrays[3], i), None)
                .unwrap();
            // the lane kernel and the one-chain solver agree to rounding
            for (a, b) in solution.mid[3 * i..3 * i + 3].iter().zip(&s.mid) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            for (a, b) in solution.root_rotation[9 * i..9 * i + 9].iter().zip(&s.root_rotation) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            assert_eq!(solution.reached[i], s.reached);
        }
        let as_f32: Vec<Vec<f32>> = arrays.iter().map(|a| a.iter().map(|&v| v as f32).collect()).collect();
        let single = two_bone_ik(Chains { root: &as_f32[0], mid: &as_f32[1], end: &as_f32[2], target: &as_f32[3], pole: None })
            .unwrap();
        let worst = single.end.iter().zip(&solution.end).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "float32 and float64 disagree by {worst}");

        let mut broken = arrays[1].clone();
        broken[3 * 15_000..3 * 15_000 + 3].copy_from_slice(&arrays[0][3 * 15_000..3 * 15_000 + 3]);
        broken[3 * 9_000] = f64::NAN;
        let err = two_bone_ik(Chains { mid: &broken, ..chains }).unwrap_err();
        assert_eq!(err, IkError::NonFinite { chain: 9_000 });
        // float32 storage: bad chains reach the f64 solvers in batches, still lowest first
        let broken_f32: Vec<f32> = broken.iter().map(|&v| v as f32).collect();
        let single_chains = Chains { root: &as_f32[0], mid: &broken_f32, end: &as_f32[2], target: &as_f32[3], pole: None };
        assert_eq!(two_bone_ik(single_chains).unwrap_err(), IkError::NonFinite { chain: 9_000 });
        let mut zero_first = as_f32[1].clone();
        zero_first[3 * 15_000..3 * 15_000 + 3].copy_from_slice(&as_f32[0][3 * 15_000..3 * 15_000 + 3]);
        zero_first[3 * 15_007] = f32::INFINITY;
        assert_eq!(
            two_bone_ik(Chains { mid: &zero_first, ..single_chains }).unwrap_err(),
            IkError::ZeroLengthBone { chain: 15_000, bone: Bone::Upper }
        );
        let short = &arrays[3][..30];
        assert!(matches!(two_bone_ik(Chains { target: short, ..chains }), Err(IkError::Shape { .. })));
    }

    #[test]
    fn coordinates_beyond_the_range_are_an_error_not_a_panic() {
        let chain = |s: f64| [[0.0, 0.0, 0.0], [0.3 * s, 0.1 * s, 0.0], [0.6 * s, 0.0, 0.05 * s], [0.4 * s, 0.2 * s, 0.1 * s]];
        for n in [1usize, 9, 40] {
            let [root, mid, end, target] = chain(1e160);
            let repeat = |p: Vec3| -> Vec<f64> { (0..n).flat_map(|_| p).collect() };
            let (root, mid, end, target) = (repeat(root), repeat(mid), repeat(end), repeat(target));
            let chains = Chains { root: &root, mid: &mid, end: &end, target: &target, pole: None };
            assert!(matches!(two_bone_ik(chains), Err(IkError::OutOfRange { chain: 0, .. })));
        }
        let [root, mid, end, target] = chain(1e50);
        let solved = solve_chain(0, root, mid, end, target, None).unwrap();
        let [root, mid, end, target] = chain(1.0);
        let unit = solve_chain(0, root, mid, end, target, None).unwrap();
        for k in 0..3 {
            assert!((solved.mid[k] - unit.mid[k] * 1e50).abs() <= 1e-12 * 1e50);
        }
    }
}
