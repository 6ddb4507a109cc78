//! Triangle meshes for the camera: unit primitives (scaled by the item's pose) and meshes given
//! as vertex lists. Positions and normals interleaved, f32.

/// A vertex: position then normal.
pub const VERTEX_FLOATS: usize = 6;

/// A triangle mesh: `VERTEX_FLOATS` floats per vertex, three vertices per triangle.
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<f32>,
}

impl TriMesh {
    pub fn n_vertices(&self) -> u32 {
        (self.vertices.len() / VERTEX_FLOATS) as u32
    }

    fn push(&mut self, p: [f32; 3], n: [f32; 3]) {
        self.vertices.extend_from_slice(&p);
        self.vertices.extend_from_slice(&n);
    }

    /// A cube from −1 to 1 on each axis.
    pub fn unit_box() -> TriMesh {
        let mut m = TriMesh {
            vertices: Vec::with_capacity(36 * VERTEX_FLOATS),
        };
        // For each axis and sign: the face's normal and two in-face axes.
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let mut n = [0.0; 3];
                n[axis] = sign;
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let corner = |a: f32, b: f32| {
                    let mut p = [0.0; 3];
                    p[axis] = sign;
                    p[u] = a;
                    p[v] = b;
                    p
                };
                // Counter-clockwise seen from outside.
                let (c0, c1, c2, c3) = if sign > 0.0 {
                    (
                        corner(-1.0, -1.0),
                        corner(1.0, -1.0),
                        corner(1.0, 1.0),
                        corner(-1.0, 1.0),
                    )
                } else {
                    (
                        corner(-1.0, -1.0),
                        corner(-1.0, 1.0),
                        corner(1.0, 1.0),
                        corner(1.0, -1.0),
                    )
                };
                for p in [c0, c1, c2, c0, c2, c3] {
                    m.push(p, n);
                }
            }
        }
        m
    }

    /// A cylinder of radius 1 from z = −1 to 1, with `segments` sides and caps.
    pub fn unit_cylinder(segments: u32) -> TriMesh {
        let segments = segments.max(3);
        let mut m = TriMesh {
            vertices: Vec::with_capacity(segments as usize * 12 * VERTEX_FLOATS),
        };
        let at = |i: u32| {
            let a = std::f32::consts::TAU * i as f32 / segments as f32;
            (a.cos(), a.sin())
        };
        for i in 0..segments {
            let (x0, y0) = at(i);
            let (x1, y1) = at(i + 1);
            // Side.
            let (n0, n1) = ([x0, y0, 0.0], [x1, y1, 0.0]);
            for (p, n) in [
                ([x0, y0, -1.0], n0),
                ([x1, y1, -1.0], n1),
                ([x1, y1, 1.0], n1),
                ([x0, y0, -1.0], n0),
                ([x1, y1, 1.0], n1),
                ([x0, y0, 1.0], n0),
            ] {
                m.push(p, n);
            }
            // Caps.
            for p in [[0.0, 0.0, 1.0], [x0, y0, 1.0], [x1, y1, 1.0]] {
                m.push(p, [0.0, 0.0, 1.0]);
            }
            for p in [[0.0, 0.0, -1.0], [x1, y1, -1.0], [x0, y0, -1.0]] {
                m.push(p, [0.0, 0.0, -1.0]);
            }
        }
        m
    }

    /// A sphere of radius 1 (latitude-longitude, `rings` × `segments`).
    pub fn unit_sphere(rings: u32, segments: u32) -> TriMesh {
        let (rings, segments) = (rings.max(2), segments.max(3));
        let mut m = TriMesh {
            vertices: Vec::with_capacity((rings * segments * 6) as usize * VERTEX_FLOATS),
        };
        let point = |r: u32, s: u32| {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            let phi = std::f32::consts::TAU * s as f32 / segments as f32;
            [
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ]
        };
        for r in 0..rings {
            for s in 0..segments {
                let (a, b, c, d) = (
                    point(r, s),
                    point(r + 1, s),
                    point(r + 1, s + 1),
                    point(r, s + 1),
                );
                for p in [a, b, c, a, c, d] {
                    m.push(p, p);
                }
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_have_whole_triangles_and_unit_normals() {
        for m in [
            TriMesh::unit_box(),
            TriMesh::unit_cylinder(24),
            TriMesh::unit_sphere(12, 24),
        ] {
            assert_eq!(m.vertices.len() % (3 * VERTEX_FLOATS), 0);
            for v in m.vertices.chunks_exact(VERTEX_FLOATS) {
                let n = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt();
                assert!((n - 1.0).abs() < 1e-5, "{v:?}");
                assert!(v[..3].iter().all(|c| c.abs() <= 1.0 + 1e-6));
            }
        }
        assert_eq!(TriMesh::unit_box().n_vertices(), 36);
    }
}
