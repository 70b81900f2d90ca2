//! Coordinates as they arrive from callers: flat `f32`/`f64` buffers of xyz triples. The core
//! computes in `f32` (parry3d's precision) and writes results back in the caller's type.

use crate::error::{GeometryError, GeometryResult};
use parry3d::math::Vector;

/// A floating-point type callers may hand us coordinates in.
pub trait Scalar: Copy + Send + Sync + PartialEq + std::fmt::Debug + 'static {
    fn to_f32(self) -> f32;
    fn to_f64(self) -> f64;
    fn from_f32(value: f32) -> Self;
    fn from_f64(value: f64) -> Self;
}

impl Scalar for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn from_f32(value: f32) -> Self {
        value
    }
    #[inline(always)]
    fn from_f64(value: f64) -> Self {
        value as f32
    }
}

impl Scalar for f64 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn from_f32(value: f32) -> Self {
        value as f64
    }
    #[inline(always)]
    fn from_f64(value: f64) -> Self {
        value
    }
}

#[inline(always)]
pub fn to_vector<T: Scalar>(xyz: &[T; 3]) -> Vector {
    Vector::new(xyz[0].to_f32(), xyz[1].to_f32(), xyz[2].to_f32())
}

#[inline(always)]
pub fn from_vector<T: Scalar>(v: Vector) -> [T; 3] {
    [T::from_f32(v.x), T::from_f32(v.y), T::from_f32(v.z)]
}

/// Views a flat buffer of `3 * N` numbers as `N` xyz triples (no copy).
pub fn as_triples<'a, T: Scalar>(
    flat: &'a [T],
    what: &'static str,
) -> GeometryResult<&'a [[T; 3]]> {
    let (triples, rest) = flat.as_chunks::<3>();
    if !rest.is_empty() {
        return Err(GeometryError::Shape {
            what,
            expected: "(N, 3)",
            got: format!("{} numbers, not a multiple of 3", flat.len()),
        });
    }
    Ok(triples)
}

/// The largest coordinate magnitude (metres) the core accepts. It computes in `f32`, whose
/// largest finite value is 3.4e38: the squared distance between two points within ±1e18 of
/// the origin is at most 3·(2e18)² = 1.2e37, and no product the kernels form is larger, so no
/// intermediate overflows. (Beyond ~1.8e19 the squares themselves overflow to infinity.)
pub const MAX_COORDINATE: f64 = 1e18;

/// Rejects NaN and infinities (a single one would silently poison a BVH or a sort), and
/// magnitudes beyond [`MAX_COORDINATE`], where the core's `f32` squares would overflow.
pub fn check_finite<T: Scalar>(triples: &[[T; 3]], what: &'static str) -> GeometryResult<()> {
    // A plain sequential scan: it runs at memory speed and is far cheaper than any query.
    for (index, xyz) in triples.iter().enumerate() {
        for &value in xyz {
            let magnitude = value.to_f64().abs();
            if magnitude.is_nan() || magnitude > MAX_COORDINATE {
                return Err(GeometryError::NonFinite {
                    what,
                    index,
                    value: value.to_f64(),
                });
            }
        }
    }
    Ok(())
}

/// A small f64 vector for the computations whose result depends on exact ties or fine
/// cancellation (rasterisation, pseudo-normals); parry's own vectors are f32.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DVec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl DVec3 {
    pub const ZERO: DVec3 = DVec3::new(0.0, 0.0, 0.0);

    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        DVec3 { x, y, z }
    }
    pub const fn splat(v: f64) -> Self {
        DVec3::new(v, v, v)
    }
    #[inline(always)]
    pub fn from_f32(v: Vector) -> Self {
        DVec3::new(v.x as f64, v.y as f64, v.z as f64)
    }
    #[inline(always)]
    pub fn from_xyz<T: Scalar>(xyz: &[T; 3]) -> Self {
        DVec3::new(xyz[0].to_f64(), xyz[1].to_f64(), xyz[2].to_f64())
    }
    #[inline(always)]
    pub fn to_xyz<T: Scalar>(self) -> [T; 3] {
        [
            T::from_f64(self.x),
            T::from_f64(self.y),
            T::from_f64(self.z),
        ]
    }
    #[inline(always)]
    pub fn to_f32(self) -> Vector {
        Vector::new(self.x as f32, self.y as f32, self.z as f32)
    }
    #[inline(always)]
    pub fn min(self, o: Self) -> Self {
        DVec3::new(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }
    #[inline(always)]
    pub fn max(self, o: Self) -> Self {
        DVec3::new(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
    #[inline(always)]
    pub fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        DVec3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    #[inline(always)]
    pub fn length_squared(self) -> f64 {
        self.dot(self)
    }
    /// The unit vector along `self`, or zero when `self` has no direction.
    pub fn normalize_or_zero(self) -> Self {
        let length = self.dot(self).sqrt();
        if length > 0.0 && length.is_finite() {
            self * (1.0 / length)
        } else {
            DVec3::ZERO
        }
    }
}

impl std::ops::Add for DVec3 {
    type Output = DVec3;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        DVec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl std::ops::AddAssign for DVec3 {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}

impl std::ops::Sub for DVec3 {
    type Output = DVec3;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        DVec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl std::ops::Mul<f64> for DVec3 {
    type Output = DVec3;
    #[inline(always)]
    fn mul(self, s: f64) -> Self {
        DVec3::new(self.x * s, self.y * s, self.z * s)
    }
}
