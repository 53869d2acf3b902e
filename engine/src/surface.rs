//! Surface meshes of volumes: the isosurface of a u8 volume (a vessel's label or probability volume) as
//! a closed, oriented triangle mesh in reference millimetres, and the topology checks that prove it.
//!
//! Marching tetrahedra on the voxel-centre lattice: each cube of eight neighbouring voxel centres is cut
//! into six tetrahedra along its main diagonal (the same cut for every cube, so neighbouring cubes agree
//! on every shared face), and each tetrahedron contributes the plane piece where the values cross the
//! level. Unlike marching cubes, no configuration is ambiguous: a mesh edge on a tetrahedron face is
//! shared by exactly the two tetrahedra on that face, so the surface is a 2-manifold without cracks. The
//! volume is padded with 0 beyond its border, so the surface is also closed where the object touches the
//! border (it is capped there). Vertices lie on lattice edges, interpolated linearly; a vertex shared by
//! tetrahedra is made once.
//!
//! ```text
//!   voxel (i, j, k) --reference_from_volume--> reference mm      (vertices, like every volume coordinate)
//!   inside = value > level                                        (triangles wound counter-clockwise seen from outside)
//! ```

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use crate::volume::Volume;

/// A triangle mesh in reference millimetres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, reference mm.
    pub vertices_mm: Vec<[f64; 3]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// A topological defect found by [`Mesh::check_closed_manifold`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MeshDefect {
    /// An edge used by one triangle only: the surface has a hole there.
    #[error("{count} boundary edges (used by one triangle): the surface is not closed")]
    Open {
        /// How many such edges.
        count: usize,
    },
    /// An edge used by more than two triangles.
    #[error("{count} edges used by more than two triangles: the surface is not a manifold")]
    NonManifoldEdges {
        /// How many such edges.
        count: usize,
    },
    /// An edge traversed twice in the same direction: neighbouring triangles disagree on the outside.
    #[error("{count} edges with inconsistent winding: the surface is not oriented")]
    Inconsistent {
        /// How many such edges.
        count: usize,
    },
    /// A vertex whose triangles do not form one fan (two sheets touching at a point).
    #[error("{count} vertices where separate sheets touch: the surface is not a manifold")]
    NonManifoldVertices {
        /// How many such vertices.
        count: usize,
    },
}

impl Mesh {
    /// Whether there is no triangle.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    fn corner(&self, index: u32) -> Vector3<f64> {
        Vector3::from(self.vertices_mm[index as usize])
    }

    /// Total area, mm^2.
    pub fn area_mm2(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.corner(i));
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Enclosed volume, mm^3 (divergence theorem): positive for a closed mesh wound outward.
    pub fn enclosed_volume_mm3(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.corner(i));
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// Checks that every edge is shared by exactly two triangles traversing it in opposite directions,
    /// and that the triangles around every vertex form one fan: a closed, oriented 2-manifold.
    pub fn check_closed_manifold(&self) -> Result<(), MeshDefect> {
        // Directed edge -> uses; an undirected edge is fine when each direction is used exactly once.
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &self.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *directed.entry((a, b)).or_default() += 1;
            }
        }
        let (mut open, mut crowded, mut inconsistent) = (0, 0, 0);
        for (&(a, b), &uses) in &directed {
            let back = directed.get(&(b, a)).copied().unwrap_or(0);
            if a < b || back == 0 {
                match (uses, back) {
                    (1, 1) => {}
                    (1, 0) | (0, 1) => open += 1,
                    (u, v) if u + v > 2 => crowded += 1,
                    _ => inconsistent += 1,
                }
            }
        }
        if crowded > 0 {
            return Err(MeshDefect::NonManifoldEdges { count: crowded });
        }
        if open > 0 {
            return Err(MeshDefect::Open { count: open });
        }
        if inconsistent > 0 {
            return Err(MeshDefect::Inconsistent { count: inconsistent });
        }
        let pinched = self.non_manifold_vertices();
        if pinched > 0 {
            return Err(MeshDefect::NonManifoldVertices { count: pinched });
        }
        Ok(())
    }

    /// Vertices whose incident triangles split into more than one fan (walking across shared edges).
    fn non_manifold_vertices(&self) -> usize {
        // For each vertex, the "next" map of its fan: in triangle (v, a, b) the fan goes a -> b.
        let mut fans: HashMap<u32, Vec<(u32, u32)>> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                fans.entry(t[k])
                    .or_default()
                    .push((t[(k + 1) % 3], t[(k + 2) % 3]));
            }
        }
        fans.values()
            .filter(|links| {
                let next: HashMap<u32, u32> = links.iter().copied().collect();
                let Some(&(start, _)) = links.first() else {
                    return false;
                };
                let mut at = start;
                let mut steps = 0;
                loop {
                    let Some(&n) = next.get(&at) else {
                        return true;
                    };
                    at = n;
                    steps += 1;
                    if at == start || steps > links.len() {
                        break;
                    }
                }
                steps != links.len()
            })
            .count()
    }
}

/// The six tetrahedra of a cube (corner bit 0 = +x, bit 1 = +y, bit 2 = +z), each a path from corner 0
/// to corner 7 along the axes in one order.
const TETRAHEDRA: [[usize; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// The isosurface `value = level` of `volume` (inside: `value > level`), with the volume padded by 0
/// beyond its border (see the module docs). Use a level between grey values (e.g. 127.5) so that no
/// voxel lies exactly on the surface.
pub fn isosurface(volume: &Volume, level: f64) -> Mesh {
    let [nx, ny, nz] = volume.geometry.dims.map(|d| d as i64);
    let value = |i: i64, j: i64, k: i64| -> f64 {
        if i < 0 || j < 0 || k < 0 || i >= nx || j >= ny || k >= nz {
            return 0.0;
        }
        f64::from(volume.voxels[((k * ny + j) * nx + i) as usize])
    };
    // Padded lattice ids: (i + 1, j + 1, k + 1) in a (nx + 2) x (ny + 2) x (nz + 2) lattice.
    let (px, py) = (nx + 2, ny + 2);
    let id = |i: i64, j: i64, k: i64| ((k + 1) * py + (j + 1)) * px + (i + 1);
    let reference_from_volume = volume.geometry.reference_from_volume();
    let mut mesh = Mesh::default();
    let mut edge_vertex: HashMap<(i64, i64), u32> = HashMap::new();
    let mut vertex_on = |mesh: &mut Mesh, a: ([i64; 3], f64), b: ([i64; 3], f64)| -> u32 {
        let (ia, ib) = (id(a.0[0], a.0[1], a.0[2]), id(b.0[0], b.0[1], b.0[2]));
        let key = (ia.min(ib), ia.max(ib));
        *edge_vertex.entry(key).or_insert_with(|| {
            let t = (level - a.1) / (b.1 - a.1);
            let p = Point3::from(a.0.map(|c| c as f64)).coords * (1.0 - t)
                + Point3::from(b.0.map(|c| c as f64)).coords * t;
            let mm = reference_from_volume.transform_point(&Point3::from(p));
            mesh.vertices_mm.push([mm.x, mm.y, mm.z]);
            (mesh.vertices_mm.len() - 1) as u32
        })
    };
    for k in -1..nz {
        for j in -1..ny {
            for i in -1..nx {
                let corners: [([i64; 3], f64); 8] = std::array::from_fn(|c| {
                    let p = [
                        i + (c & 1) as i64,
                        j + ((c >> 1) & 1) as i64,
                        k + ((c >> 2) & 1) as i64,
                    ];
                    (p, value(p[0], p[1], p[2]))
                });
                let inside = corners.iter().filter(|(_, v)| *v > level).count();
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tetra in TETRAHEDRA {
                    let t = tetra.map(|c| corners[c]);
                    emit_tetrahedron(&mut mesh, &t, level, &mut vertex_on);
                }
            }
        }
    }
    // Each vertex is on a lattice edge between an inside and an outside voxel; orient every triangle
    // so that its normal points from the inside corner of the tetrahedron that made it: done in
    // `emit_tetrahedron`.
    mesh
}

/// The surface piece of one tetrahedron (corner lattice points and values), wound outward.
fn emit_tetrahedron(
    mesh: &mut Mesh,
    corners: &[([i64; 3], f64); 4],
    level: f64,
    vertex_on: &mut impl FnMut(&mut Mesh, ([i64; 3], f64), ([i64; 3], f64)) -> u32,
) {
    let (inside, outside): (Vec<usize>, Vec<usize>) = (0..4).partition(|&c| corners[c].1 > level);
    if inside.is_empty() || outside.is_empty() {
        return;
    }
    let point = |c: usize| Vector3::from(corners[c].0.map(|v| v as f64));
    // Outward: from the inside corners' centre towards the outside corners' centre.
    let centre = |cs: &[usize]| cs.iter().map(|&c| point(c)).sum::<Vector3<f64>>() / cs.len() as f64;
    let outward = centre(&outside) - centre(&inside);
    let mut polygon: Vec<(u32, Vector3<f64>)> = Vec::with_capacity(4);
    let mut crossing = |a: usize, b: usize, mesh: &mut Mesh| {
        let t = (level - corners[a].1) / (corners[b].1 - corners[a].1);
        let position = point(a) * (1.0 - t) + point(b) * t;
        (vertex_on(mesh, corners[a], corners[b]), position)
    };
    if inside.len() == 2 {
        // A quad: around it the crossings alternate between the two inside corners' edges.
        let (a, b) = (inside[0], inside[1]);
        let (c, d) = (outside[0], outside[1]);
        for (p, q) in [(a, c), (a, d), (b, d), (b, c)] {
            polygon.push(crossing(p, q, mesh));
        }
    } else {
        let (apex, others) = if inside.len() == 1 {
            (inside[0], outside)
        } else {
            (outside[0], inside)
        };
        for o in others {
            polygon.push(crossing(apex, o, mesh));
        }
    }
    let mut triangle = |x: usize, y: usize, z: usize| {
        let (px, py, pz) = (polygon[x].1, polygon[y].1, polygon[z].1);
        let normal = (py - px).cross(&(pz - px));
        let (ix, iy, iz) = (polygon[x].0, polygon[y].0, polygon[z].0);
        if ix == iy || iy == iz || ix == iz {
            return;
        }
        mesh.triangles.push(if normal.dot(&outward) >= 0.0 {
            [ix, iy, iz]
        } else {
            [ix, iz, iy]
        });
    };
    triangle(0, 1, 2);
    if polygon.len() == 4 {
        triangle(0, 2, 3);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::VolumeGeometry;

    /// A volume with `inside(p_mm)` voxels at 255, others 0.
    fn label(dims: [u32; 3], spacing: f64, inside: impl Fn(Vector3<f64>) -> bool) -> Volume {
        let geometry =
            VolumeGeometry::new(Vector3::new(-10.0, 5.0, 2.0), Vector3::repeat(spacing), dims).unwrap();
        let mut v = Volume::zeros(geometry.clone());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = geometry.reference_from_volume().transform_point(&Point3::new(
                        f64::from(i),
                        f64::from(j),
                        f64::from(k),
                    ));
                    if inside(p.coords) {
                        v.voxels[geometry.index(i, j, k)] = 255;
                    }
                }
            }
        }
        v
    }

    #[test]
    fn a_sphere_gives_a_closed_manifold_of_its_volume_and_radius() {
        let centre = Vector3::new(-10.0 + 10.0, 5.0 + 10.0, 2.0 + 10.0);
        let radius = 6.0;
        let v = label([41, 41, 41], 0.5, |p| (p - centre).norm() < radius);
        let mesh = isosurface(&v, 127.5);
        mesh.check_closed_manifold().unwrap();
        let expected = 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3);
        let volume = mesh.enclosed_volume_mm3();
        assert!(
            (volume - expected).abs() / expected < 0.03,
            "enclosed {volume:.1} mm^3, sphere {expected:.1} mm^3"
        );
        for p in &mesh.vertices_mm {
            let r = (Vector3::from(*p) - centre).norm();
            assert!((r - radius).abs() <= 0.5, "a vertex {r:.2} mm from the centre");
        }
    }

    #[test]
    fn a_tube_through_the_border_is_capped_there_and_stays_a_closed_manifold() {
        let axis_y = 5.0 + 6.0;
        let axis_z = 2.0 + 6.0;
        let v = label([30, 25, 25], 0.5, |p| {
            ((p.y - axis_y).powi(2) + (p.z - axis_z).powi(2)).sqrt() < 3.0
        });
        let mesh = isosurface(&v, 127.5);
        mesh.check_closed_manifold().unwrap();
        // The caps close the tube half a voxel outside the first and last voxel centres.
        let length = 29.0 * 0.5 + 0.5;
        let expected = std::f64::consts::PI * 9.0 * length;
        let volume = mesh.enclosed_volume_mm3();
        assert!(
            (volume - expected).abs() / expected < 0.06,
            "enclosed {volume:.1} mm^3, tube {expected:.1} mm^3"
        );
    }

    #[test]
    fn voxels_touching_only_at_an_edge_or_a_corner_still_give_a_manifold() {
        let geometry = VolumeGeometry::new(Vector3::zeros(), Vector3::repeat(1.0), [4, 4, 4]).unwrap();
        let mut v = Volume::zeros(geometry.clone());
        for (i, j, k) in [(1, 1, 1), (2, 2, 1), (2, 1, 2), (1, 2, 2), (0, 0, 0), (3, 3, 3)] {
            v.voxels[geometry.index(i, j, k)] = 200;
        }
        let mesh = isosurface(&v, 127.5);
        assert!(!mesh.is_empty());
        mesh.check_closed_manifold().unwrap();
        assert!(mesh.enclosed_volume_mm3() > 0.0);
    }

    #[test]
    fn a_hole_and_a_flipped_triangle_are_found() {
        let v = label([12, 12, 12], 1.0, |p| {
            (p - Vector3::new(-4.0, 11.0, 8.0)).norm() < 3.5
        });
        let mut mesh = isosurface(&v, 127.5);
        mesh.check_closed_manifold().unwrap();
        let mut flipped = mesh.clone();
        flipped.triangles[0].swap(1, 2);
        assert!(matches!(
            flipped.check_closed_manifold(),
            Err(MeshDefect::Inconsistent { .. })
        ));
        mesh.triangles.pop();
        assert!(matches!(
            mesh.check_closed_manifold(),
            Err(MeshDefect::Open { count: 3 })
        ));
    }

    #[test]
    fn an_empty_or_full_volume_gives_no_or_a_box_surface() {
        let empty = label([5, 5, 5], 1.0, |_| false);
        assert!(isosurface(&empty, 127.5).is_empty());
        let full = label([5, 5, 5], 1.0, |_| true);
        let mesh = isosurface(&full, 127.5);
        mesh.check_closed_manifold().unwrap();
        // Capped half a voxel outside the outer centres: a 5 mm cube, less its rounded edges.
        let volume = mesh.enclosed_volume_mm3();
        assert!((100.0..=125.0).contains(&volume), "{volume}");
    }
}
