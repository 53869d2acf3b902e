//! Surface meshes as files 3D Slicer, `ParaView` and mesh tools open: VTK legacy `PolyData` (`.vtk`),
//! binary STL (`.stl`) and ASCII PLY (`.ply`), chosen by the extension.
//!
//! Coordinates are written as they are in the mesh: reference millimetres, which for marus volumes is
//! ITK's LPS. The VTK file says so in its title line (`SPACE=LPS`), which is how 3D Slicer (4.11 and
//! later) tells LPS from RAS when it loads a model; STL and PLY carry no such field, and Slicer takes
//! them as LPS by default.
//!
//! A file is written to `NAME.partial` and renamed when complete, so a reader never sees half a mesh.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::io::IoError;
use crate::surface::Mesh;

/// The mesh formats, by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// VTK legacy ASCII `PolyData`.
    Vtk,
    /// Binary STL.
    Stl,
    /// ASCII PLY.
    Ply,
}

impl MeshFormat {
    /// The format of `path`'s extension, if it is one of the three.
    pub fn of(path: &Path) -> Option<Self> {
        let extension = path.extension()?.to_str()?.to_ascii_lowercase();
        match extension.as_str() {
            "vtk" => Some(Self::Vtk),
            "stl" => Some(Self::Stl),
            "ply" => Some(Self::Ply),
            _ => None,
        }
    }
}

/// Writes `mesh` to `path` in the format of its extension (`.vtk`, `.stl` or `.ply`); `title` goes into
/// the formats that have one (VTK's title line, PLY's comment).
pub fn write_mesh(path: &Path, mesh: &Mesh, title: &str) -> Result<(), IoError> {
    let Some(format) = MeshFormat::of(path) else {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: "mesh format: the extension must be .vtk, .stl or .ply".into(),
        });
    };
    if mesh.triangles.len() > u32::MAX as usize {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            what: format!(
                "{} triangles (STL and the writers count in u32)",
                mesh.triangles.len()
            ),
        });
    }
    let io_error = |source| IoError::Io {
        path: path.to_path_buf(),
        source,
    };
    let partial = PathBuf::from(format!("{}.partial", path.display()));
    let file = std::fs::File::create(&partial).map_err(io_error)?;
    let mut out = BufWriter::new(file);
    let written = match format {
        MeshFormat::Vtk => write_vtk(&mut out, mesh, title),
        MeshFormat::Stl => write_stl(&mut out, mesh, title),
        MeshFormat::Ply => write_ply(&mut out, mesh, title),
    }
    .and_then(|()| out.flush());
    drop(out);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&partial);
        return Err(io_error(e));
    }
    std::fs::rename(&partial, path).map_err(io_error)
}

/// One line of text without line breaks (they would end the header line early).
fn one_line(title: &str) -> String {
    title.replace(['\n', '\r'], " ")
}

fn write_vtk(out: &mut impl Write, mesh: &Mesh, title: &str) -> std::io::Result<()> {
    writeln!(out, "# vtk DataFile Version 4.2")?;
    // 256 characters at most in the title line (VTK's limit).
    let mut line = format!("{} SPACE=LPS", one_line(title));
    line.truncate(250);
    writeln!(out, "{line}")?;
    writeln!(out, "ASCII")?;
    writeln!(out, "DATASET POLYDATA")?;
    writeln!(out, "POINTS {} double", mesh.vertices_mm.len())?;
    for [x, y, z] in &mesh.vertices_mm {
        writeln!(out, "{x} {y} {z}")?;
    }
    writeln!(
        out,
        "POLYGONS {} {}",
        mesh.triangles.len(),
        4 * mesh.triangles.len()
    )?;
    for [a, b, c] in &mesh.triangles {
        writeln!(out, "3 {a} {b} {c}")?;
    }
    Ok(())
}

fn write_stl(out: &mut impl Write, mesh: &Mesh, title: &str) -> std::io::Result<()> {
    // An 80-byte header that must not start with "solid" (readers would take the file as ASCII).
    let mut header = [b' '; 80];
    let text = format!("marus: {}", one_line(title));
    let n = text.len().min(80);
    header[..n].copy_from_slice(&text.as_bytes()[..n]);
    out.write_all(&header)?;
    out.write_all(&(mesh.triangles.len() as u32).to_le_bytes())?;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| nalgebra::Vector3::from(mesh.vertices_mm[i as usize]));
        let normal = (b - a).cross(&(c - a));
        let normal = if normal.norm() > 0.0 {
            normal.normalize()
        } else {
            normal
        };
        for v in [normal, a, b, c] {
            for coordinate in v.iter() {
                out.write_all(&(*coordinate as f32).to_le_bytes())?;
            }
        }
        out.write_all(&0u16.to_le_bytes())?;
    }
    Ok(())
}

fn write_ply(out: &mut impl Write, mesh: &Mesh, title: &str) -> std::io::Result<()> {
    writeln!(out, "ply")?;
    writeln!(out, "format ascii 1.0")?;
    writeln!(out, "comment {} (reference mm, LPS)", one_line(title))?;
    writeln!(out, "element vertex {}", mesh.vertices_mm.len())?;
    writeln!(out, "property double x")?;
    writeln!(out, "property double y")?;
    writeln!(out, "property double z")?;
    writeln!(out, "element face {}", mesh.triangles.len())?;
    writeln!(out, "property list uchar uint vertex_indices")?;
    writeln!(out, "end_header")?;
    for [x, y, z] in &mesh.vertices_mm {
        writeln!(out, "{x} {y} {z}")?;
    }
    for [a, b, c] in &mesh.triangles {
        writeln!(out, "3 {a} {b} {c}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> Mesh {
        Mesh {
            vertices_mm: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn each_format_holds_every_vertex_and_triangle() {
        let dir = tempfile::tempdir().unwrap();
        let mesh = tetrahedron();
        mesh.check_closed_manifold().unwrap();
        let vtk = dir.path().join("m.vtk");
        write_mesh(&vtk, &mesh, "a\ntetrahedron").unwrap();
        let text = std::fs::read_to_string(&vtk).unwrap();
        assert!(text.lines().nth(1).unwrap().ends_with("SPACE=LPS"));
        assert!(text.contains("POINTS 4 double\n"));
        assert!(text.contains("POLYGONS 4 16\n3 0 2 1\n"));
        let stl = dir.path().join("m.stl");
        write_mesh(&stl, &mesh, "tetrahedron").unwrap();
        let bytes = std::fs::read(&stl).unwrap();
        assert_eq!(bytes.len(), 84 + 4 * 50);
        assert_eq!(u32::from_le_bytes(bytes[80..84].try_into().unwrap()), 4);
        assert!(!bytes.starts_with(b"solid"));
        let ply = dir.path().join("m.ply");
        write_mesh(&ply, &mesh, "tetrahedron").unwrap();
        let text = std::fs::read_to_string(&ply).unwrap();
        assert!(text.contains("element face 4\n"));
        assert_eq!(text.lines().count(), 10 + 4 + 4);
        assert!(!dir.path().join("m.ply.partial").exists());
    }

    #[test]
    fn an_unknown_extension_is_refused_naming_the_formats() {
        let dir = tempfile::tempdir().unwrap();
        let err = write_mesh(&dir.path().join("m.obj"), &tetrahedron(), "").unwrap_err();
        assert!(err.to_string().contains(".vtk, .stl or .ply"), "{err}");
    }
}
