//! Filled voxelisation on one world-anchored lattice, and the volume of one solid inside another.
//!
//! Voxel centres sit at `((i + ½)·pitch, (j + ½)·pitch, (k + ½)·pitch)` for integers i, j, k, so
//! every mesh is voxelised on the same lattice whatever its placement. A mesh is rasterised by
//! columns: each triangle's xy-shadow is tested against the column centres it covers, giving the
//! z at which that column's vertical line crosses the surface and the direction (winding ±1).
//! Along a column the centres whose winding number is non-zero are inside. Ties (a column through
//! an edge or a vertex) follow the top-left rule of rasterisers with exactly antisymmetric edge
//! functions, so a column crosses a watertight surface an even number of times, never one extra.
//!
//! The object's solid is stored once as runs of inside voxels per column; a moving mesh (a hand)
//! is rasterised afresh each frame over the object's columns only, and its inside intervals are
//! intersected with the object's runs: no per-frame structure beyond one reused scratch buffer.

use crate::coords::DVec3;
use parry3d::math::Vector;

use crate::error::{GeometryError, GeometryResult};

/// A generous bound on the columns of one voxelisation (about 16 M, 64 MB of offsets).
const MAX_COLUMNS: u128 = 1 << 24;
/// The largest lattice index (coordinate / pitch) a voxelised solid may reach: layer and
/// column indices are i64 and their differences must not overflow, and f64 still resolves
/// single voxels at 1e15.
const MAX_LATTICE_INDEX: f64 = 1e15;

/// A rectangle of lattice columns: i in `[i0, i0 + nx)`, j in `[j0, j0 + ny)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColumnWindow {
    pub i0: i64,
    pub j0: i64,
    pub nx: usize,
    pub ny: usize,
}

impl ColumnWindow {
    /// Columns whose centres fall within `[lo, hi]` in x and y.
    fn covering(lo: DVec3, hi: DVec3, pitch: f64) -> GeometryResult<Self> {
        for coordinate in [lo.x, lo.y, lo.z, hi.x, hi.y, hi.z] {
            let cells = coordinate / pitch;
            if cells.is_nan() || cells.abs() > MAX_LATTICE_INDEX {
                return Err(GeometryError::LatticeOutOfRange {
                    pitch,
                    coordinate,
                    cells,
                });
            }
        }
        let first = |v: f64| (v / pitch - 0.5).ceil();
        let last = |v: f64| (v / pitch - 0.5).floor();
        let (i0, i1) = (first(lo.x), last(hi.x));
        let (j0, j1) = (first(lo.y), last(hi.y));
        let nx = (i1 - i0 + 1.0).max(0.0);
        let ny = (j1 - j0 + 1.0).max(0.0);
        let cells = nx * ny;
        // `is_nan` as well: a NaN count must not slip past the limit.
        if cells.is_nan() || cells > MAX_COLUMNS as f64 {
            return Err(GeometryError::LatticeTooLarge {
                pitch,
                cells: if cells.is_finite() {
                    cells as u128
                } else {
                    u128::MAX
                },
                limit: MAX_COLUMNS,
            });
        }
        Ok(ColumnWindow {
            i0: i0 as i64,
            j0: j0 as i64,
            nx: nx as usize,
            ny: ny as usize,
        })
    }

    fn intersect(&self, other: &ColumnWindow) -> ColumnWindow {
        let i0 = self.i0.max(other.i0);
        let j0 = self.j0.max(other.j0);
        let i1 = (self.i0 + self.nx as i64).min(other.i0 + other.nx as i64);
        let j1 = (self.j0 + self.ny as i64).min(other.j0 + other.ny as i64);
        ColumnWindow {
            i0,
            j0,
            nx: (i1 - i0).max(0) as usize,
            ny: (j1 - j0).max(0) as usize,
        }
    }

    fn len(&self) -> usize {
        self.nx * self.ny
    }
}

#[derive(Clone, Copy, Debug)]
struct Crossing {
    column: u32,
    z: f64,
    winding: i32,
}

/// Buffers reused from one rasterisation to the next (per thread), so that a frame allocates
/// nothing once they have grown to size.
#[derive(Default)]
pub struct Scratch {
    crossings: Vec<Crossing>,
    sorted: Vec<Crossing>,
    column_start: Vec<u32>,
}

/// The edge function of the directed 2D edge u→v at p, computed so that swapping u and v gives
/// exactly the negated value: the two faces sharing an edge then agree on which side a column
/// centre lies, bit for bit.
#[inline(always)]
fn edge_function(u: [f64; 2], v: [f64; 2], p: [f64; 2]) -> f64 {
    let raw =
        |u: [f64; 2], v: [f64; 2]| (v[0] - u[0]) * (p[1] - u[1]) - (v[1] - u[1]) * (p[0] - u[0]);
    if (u[0], u[1]) <= (v[0], v[1]) {
        raw(u, v)
    } else {
        -raw(v, u)
    }
}

/// Top-left rule for a counter-clockwise triangle: a centre exactly on an edge belongs to the
/// triangle only if the edge is a left edge (going down) or a top edge (horizontal, going left).
#[inline(always)]
fn owns_edge(u: [f64; 2], v: [f64; 2]) -> bool {
    v[1] < u[1] || (v[1] == u[1] && v[0] < u[0])
}

/// Appends, for every triangle and every column centre in `window` inside its xy-shadow, the z of
/// the crossing and its winding (+1 for faces whose normal points down, -1 up).
fn rasterise<F: Fn(u32) -> DVec3>(
    vertex: F,
    faces: &[[u32; 3]],
    pitch: f64,
    window: &ColumnWindow,
    crossings: &mut Vec<Crossing>,
) {
    crossings.clear();
    if window.len() == 0 {
        return;
    }
    let (wi1, wj1) = (
        window.i0 + window.nx as i64 - 1,
        window.j0 + window.ny as i64 - 1,
    );
    for face in faces {
        let (a, mut b, mut c) = (vertex(face[0]), vertex(face[1]), vertex(face[2]));
        let a2 = [a.x, a.y];
        let area = edge_function(a2, [b.x, b.y], [c.x, c.y]);
        if area == 0.0 {
            // Seen edge-on from above: a vertical line crosses the surface at its neighbours.
            continue;
        }
        let winding = if area > 0.0 { -1 } else { 1 };
        if area < 0.0 {
            std::mem::swap(&mut b, &mut c);
        }
        let (b2, c2) = ([b.x, b.y], [c.x, c.y]);
        let area = area.abs();
        let lo = a.min(b).min(c);
        let hi = a.max(b).max(c);
        let i_lo = ((lo.x / pitch - 0.5).ceil() as i64).max(window.i0);
        let i_hi = ((hi.x / pitch - 0.5).floor() as i64).min(wi1);
        let j_lo = ((lo.y / pitch - 0.5).ceil() as i64).max(window.j0);
        let j_hi = ((hi.y / pitch - 0.5).floor() as i64).min(wj1);
        let (own_bc, own_ca, own_ab) = (owns_edge(b2, c2), owns_edge(c2, a2), owns_edge(a2, b2));
        for i in i_lo..=i_hi {
            let x = (i as f64 + 0.5) * pitch;
            for j in j_lo..=j_hi {
                let p = [x, (j as f64 + 0.5) * pitch];
                let wa = edge_function(b2, c2, p);
                let wb = edge_function(c2, a2, p);
                let wc = edge_function(a2, b2, p);
                let inside = (wa > 0.0 || (wa == 0.0 && own_bc))
                    && (wb > 0.0 || (wb == 0.0 && own_ca))
                    && (wc > 0.0 || (wc == 0.0 && own_ab));
                if inside {
                    let z = (wa * a.z + wb * b.z + wc * c.z) / area;
                    let column = (i - window.i0) as usize * window.ny + (j - window.j0) as usize;
                    crossings.push(Crossing {
                        column: column as u32,
                        z,
                        winding,
                    });
                }
            }
        }
    }
}

/// Groups the crossings by column (counting sort) and orders each column's crossings by z.
fn sort_by_column(scratch: &mut Scratch, columns: usize) {
    let Scratch {
        crossings,
        sorted,
        column_start,
    } = scratch;
    column_start.clear();
    column_start.resize(columns + 1, 0);
    for c in crossings.iter() {
        column_start[c.column as usize + 1] += 1;
    }
    for k in 0..columns {
        column_start[k + 1] += column_start[k];
    }
    sorted.clear();
    sorted.resize(
        crossings.len(),
        Crossing {
            column: 0,
            z: 0.0,
            winding: 0,
        },
    );
    // Fill using column_start[c] as a cursor, then shift the cursors back.
    for c in crossings.iter() {
        let at = &mut column_start[c.column as usize];
        sorted[*at as usize] = *c;
        *at += 1;
    }
    for k in (1..=columns).rev() {
        column_start[k] = column_start[k - 1];
    }
    column_start[0] = 0;
    for k in 0..columns {
        let run = &mut sorted[column_start[k] as usize..column_start[k + 1] as usize];
        if run.len() > 1 {
            run.sort_unstable_by(|p, q| p.z.total_cmp(&q.z));
        }
    }
}

/// Calls `inside(k_start, k_end)` for each half-open run of voxel layers of one column whose
/// centres have a non-zero winding number, given that column's crossings sorted by z.
#[inline]
fn inside_runs(crossings: &[Crossing], pitch: f64, mut inside: impl FnMut(i64, i64)) {
    // Clamped: a moving mesh far beyond the object's lattice range (which `covering` bounds)
    // still meets its runs correctly, and no difference of two layers can overflow.
    let layer = |z: f64| {
        (z / pitch - 0.5)
            .ceil()
            .clamp(-2.0 * MAX_LATTICE_INDEX, 2.0 * MAX_LATTICE_INDEX) as i64
    };
    let mut winding = 0;
    let mut entered_at = 0.0;
    for c in crossings {
        let was_inside = winding != 0;
        winding += c.winding;
        if !was_inside && winding != 0 {
            entered_at = c.z;
        } else if was_inside && winding == 0 {
            let (k0, k1) = (layer(entered_at), layer(c.z));
            if k0 < k1 {
                inside(k0, k1);
            }
        }
    }
}

fn bounds<F: Fn(u32) -> DVec3>(vertex: &F, faces: &[[u32; 3]]) -> (DVec3, DVec3) {
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for face in faces {
        for &v in face {
            let p = vertex(v);
            lo = lo.min(p);
            hi = hi.max(p);
        }
    }
    (lo, hi)
}

pub fn check_pitch(pitch: f64) -> GeometryResult<()> {
    if pitch.is_finite() && pitch > 0.0 {
        Ok(())
    } else {
        Err(GeometryError::InvalidPitch(pitch))
    }
}

/// A watertight mesh's filled voxelisation: per column of its window, the runs of voxel layers
/// whose centres lie inside.
pub struct SolidVoxels {
    pitch: f64,
    window: ColumnWindow,
    column_start: Vec<u32>,
    runs: Vec<[i64; 2]>,
    voxel_count: u64,
}

impl SolidVoxels {
    /// Voxelises the solid bounded by `faces` (which must form a watertight surface).
    pub fn build(vertices: &[Vector], faces: &[[u32; 3]], pitch: f64) -> GeometryResult<Self> {
        check_pitch(pitch)?;
        let vertex = |i: u32| DVec3::from_f32(vertices[i as usize]);
        let (lo, hi) = bounds(&vertex, faces);
        let window = ColumnWindow::covering(lo, hi, pitch)?;
        let mut scratch = Scratch::default();
        rasterise(vertex, faces, pitch, &window, &mut scratch.crossings);
        sort_by_column(&mut scratch, window.len());
        let mut column_start = Vec::with_capacity(window.len() + 1);
        let mut runs = Vec::new();
        let mut voxel_count = 0u64;
        column_start.push(0u32);
        for k in 0..window.len() {
            let column = &scratch.sorted
                [scratch.column_start[k] as usize..scratch.column_start[k + 1] as usize];
            inside_runs(column, pitch, |k0, k1| {
                runs.push([k0, k1]);
                voxel_count += (k1 - k0) as u64;
            });
            column_start.push(runs.len() as u32);
        }
        Ok(SolidVoxels {
            pitch,
            window,
            column_start,
            runs,
            voxel_count,
        })
    }

    pub fn voxel_count(&self) -> u64 {
        self.voxel_count
    }

    /// Volume of the voxelised solid, m³ (voxel count × pitch³).
    pub fn volume(&self) -> f64 {
        self.voxel_count as f64 * self.pitch.powi(3)
    }

    /// Number of this solid's voxel centres that lie inside the solid bounded by `faces` over
    /// `vertex` (a watertight surface, on the same lattice).
    pub fn count_inside<F: Fn(u32) -> DVec3>(
        &self,
        vertex: F,
        faces: &[[u32; 3]],
        scratch: &mut Scratch,
    ) -> u64 {
        let (lo, hi) = bounds(&vertex, faces);
        // Both windows come from finite, validated coordinates; an empty overlap counts nothing.
        let Ok(own) = ColumnWindow::covering(lo, hi, self.pitch) else {
            return self.count_inside_window(&vertex, faces, &self.window, scratch);
        };
        let window = own.intersect(&self.window);
        self.count_inside_window(&vertex, faces, &window, scratch)
    }

    fn count_inside_window<F: Fn(u32) -> DVec3>(
        &self,
        vertex: &F,
        faces: &[[u32; 3]],
        window: &ColumnWindow,
        scratch: &mut Scratch,
    ) -> u64 {
        if window.len() == 0 {
            return 0;
        }
        rasterise(vertex, faces, self.pitch, window, &mut scratch.crossings);
        if scratch.crossings.is_empty() {
            return 0;
        }
        sort_by_column(scratch, window.len());
        let mut count = 0u64;
        for i in 0..window.nx {
            for j in 0..window.ny {
                let local = i * window.ny + j;
                let column = &scratch.sorted[scratch.column_start[local] as usize
                    ..scratch.column_start[local + 1] as usize];
                if column.is_empty() {
                    continue;
                }
                let object_column = (window.i0 - self.window.i0) as usize + i;
                let object_column =
                    object_column * self.window.ny + (window.j0 - self.window.j0) as usize + j;
                let object_runs = &self.runs[self.column_start[object_column] as usize
                    ..self.column_start[object_column + 1] as usize];
                if object_runs.is_empty() {
                    continue;
                }
                inside_runs(column, self.pitch, |k0, k1| {
                    for run in object_runs {
                        let overlap = run[1].min(k1) - run[0].max(k0);
                        if overlap > 0 {
                            count += overlap as u64;
                        }
                    }
                });
            }
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `test_shapes::cuboid` as parry vectors and u32 faces, as this module's meshes hold them.
    fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> (Vec<Vector>, Vec<[u32; 3]>) {
        let (vertices, faces) = crate::test_shapes::cuboid(lo, hi);
        (
            vertices
                .into_iter()
                .map(|[x, y, z]| Vector::new(x, y, z))
                .collect(),
            faces.into_iter().map(|f| f.map(|i| i as u32)).collect(),
        )
    }

    #[test]
    fn box_voxel_count_is_the_number_of_lattice_centres_inside() {
        let (v, f) = cuboid([0.013, -0.021, 0.002], [0.118, 0.047, 0.061]);
        let pitch = 0.01;
        let voxels = SolidVoxels::build(&v, &f, pitch).unwrap();
        let centres = |lo: f32, hi: f32| {
            (-100..100)
                .filter(|&i| {
                    let c = (i as f64 + 0.5) * pitch;
                    c > lo as f64 && c < hi as f64
                })
                .count() as u64
        };
        let expected = centres(0.013, 0.118) * centres(-0.021, 0.047) * centres(0.002, 0.061);
        assert_eq!(voxels.voxel_count(), expected);
    }

    #[test]
    fn columns_through_edges_and_vertices_are_counted_once() {
        // Dyadic coordinates are exact in f32 and f64, so box corners, box edges and the faces'
        // diagonals lie exactly on column centres and every tie rule is exercised.
        let (v, f) = cuboid([0.125, 0.125, 0.125], [1.125, 0.875, 0.625]);
        let voxels = SolidVoxels::build(&v, &f, 0.25).unwrap();
        // x centres 0.125..1.125 (left edge owned, right not): 4; y 0.125..0.875 (top owned,
        // bottom not): 3; z centres in [0.125, 0.625): 2. A doubly counted or missed crossing
        // would leave a column open and lose all of it.
        assert_eq!(voxels.voxel_count(), 4 * 3 * 2);
    }

    #[test]
    fn intersection_of_two_boxes_counts_the_overlap() {
        let (va, fa) = cuboid([0.0, 0.0, 0.0], [0.1, 0.1, 0.1]);
        let (vb, fb) = cuboid([0.05, 0.02, -0.03], [0.2, 0.07, 0.04]);
        let pitch = 0.005;
        let object = SolidVoxels::build(&vb, &fb, pitch).unwrap();
        let mut scratch = Scratch::default();
        let inside = object.count_inside(|i| DVec3::from_f32(va[i as usize]), &fa, &mut scratch);
        // Overlap box [0.05,0.1] x [0.02,0.07] x [0,0.04]: 10 x 10 x 8 centres.
        assert_eq!(inside, 10 * 10 * 8);
        let itself = object.count_inside(|i| DVec3::from_f32(vb[i as usize]), &fb, &mut scratch);
        assert_eq!(itself, object.voxel_count());
    }
}
