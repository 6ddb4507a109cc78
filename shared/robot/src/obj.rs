//! A minimal Wavefront OBJ reader: vertex positions only, which is all a convex collision hull
//! needs. Meshes arrive as bytes from the caller, so this never touches files.

use thiserror::Error;

/// Why an OBJ mesh could not be read.
#[derive(Debug, Error, PartialEq)]
pub enum ObjError {
    /// The bytes are not UTF-8 text.
    #[error("mesh {mesh}: not UTF-8 text")]
    NotText {
        /// The mesh's name.
        mesh: String,
    },
    /// A `v` line has fewer than three finite numbers.
    #[error("mesh {mesh}, line {line}: bad vertex {text:?}")]
    BadVertex {
        /// The mesh's name.
        mesh: String,
        /// 1-based line number.
        line: usize,
        /// The line as written.
        text: String,
    },
    /// Fewer than four vertices: no volume to make a hull of.
    #[error("mesh {mesh}: {n_vertices} vertices, a hull needs at least 4")]
    TooFewVertices {
        /// The mesh's name.
        mesh: String,
        /// How many vertices were read.
        n_vertices: usize,
    },
}

/// Reads the vertex positions (`v x y z` lines, in metres as written) of an OBJ file.
pub fn read_vertices(mesh: &str, bytes: &[u8]) -> Result<Vec<[f32; 3]>, ObjError> {
    let text = std::str::from_utf8(bytes).map_err(|_| ObjError::NotText { mesh: mesh.into() })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if words.next() != Some("v") {
            continue;
        }
        let bad = || ObjError::BadVertex {
            mesh: mesh.into(),
            line: i + 1,
            text: line.into(),
        };
        let mut xyz = [0.0_f32; 3];
        for c in &mut xyz {
            *c = words
                .next()
                .and_then(|w| w.parse::<f32>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(bad)?;
        }
        out.push(xyz);
    }
    if out.len() < 4 {
        return Err(ObjError::TooFewVertices {
            mesh: mesh.into(),
            n_vertices: out.len(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_vertices_and_rejects_garbage() {
        let ok = b"# c\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n";
        assert_eq!(read_vertices("t", ok).unwrap().len(), 4);
        let bad = b"v 0 0 0\nv 1 x 0\n";
        assert!(matches!(
            read_vertices("t", bad),
            Err(ObjError::BadVertex { line: 2, .. })
        ));
        assert!(matches!(
            read_vertices("t", b"v 0 0 0\n"),
            Err(ObjError::TooFewVertices { n_vertices: 1, .. })
        ));
    }
}
