//! Shapes the unit tests of several modules build meshes from.

/// An axis-aligned box with corners `lo`..`hi` as 8 vertices (vertex k has `hi` on axis a where
/// bit a of k is set) and 12 outward-facing triangles.
pub fn cuboid<T: Copy>(lo: [T; 3], hi: [T; 3]) -> (Vec<[T; 3]>, Vec<[i64; 3]>) {
    let vertices = (0..8)
        .map(|k| [0, 1, 2].map(|a| if k >> a & 1 == 1 { hi[a] } else { lo[a] }))
        .collect();
    let faces = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6], // z- / z+
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7], // y- / y+
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5], // x- / x+
    ];
    (vertices, faces)
}
