//! Real peers: volumes and sequences we write are opened by SimpleITK (ITK's readers, what 3D Slicer
//! and ITK-SNAP use) and pynrrd; files SimpleITK writes are read by us. Needs `python3` with
//! `SimpleITK`, `nrrd` (pynrrd) and `numpy` (`scripts/setup.sh` installs them).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use marus_engine::io::{
    ReadLimits, Sequence, SequenceFrame, VolumeWriteOptions, read_scalar_volume, read_volume, write_sequence,
    write_volume,
};
use marus_engine::{GrayImage, Volume, VolumeGeometry};
use nalgebra::{Rotation3, Vector3};

/// Runs a Python script and returns its stdout; fails with what to install when the modules are missing.
fn python(script: &str) -> String {
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}): install python3 and `pip install SimpleITK pynrrd numpy` (scripts/setup.sh does)"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("ModuleNotFoundError"),
        "python3 lacks a module: `pip install SimpleITK pynrrd numpy` (scripts/setup.sh does it)\n{stderr}"
    );
    assert!(out.status.success(), "python failed:\n{stderr}");
    String::from_utf8(out.stdout).unwrap()
}

fn numbers(line: &str) -> Vec<f64> {
    line.split_whitespace().map(|t| t.parse().unwrap()).collect()
}

fn test_volume() -> Volume {
    let direction = Rotation3::from_euler_angles(0.4, 0.1, -0.7).into_inner();
    let geometry = VolumeGeometry::with_direction(
        Vector3::new(-12.5, 40.25, 7.0),
        Vector3::new(0.5, 0.75, 1.25),
        [6, 4, 3],
        direction,
    )
    .unwrap();
    let voxels = (0..geometry.voxel_count()).map(|i| (i * 7 % 256) as u8).collect();
    Volume { geometry, voxels }
}

/// Prints size, origin, spacing, direction (row-major, ITK) and voxels (2,1,0), (5,3,2) as SimpleITK sees them.
const SITK_PROBE: &str = r"
import sys, SimpleITK as sitk
im = sitk.ReadImage(sys.argv[1])
print(*im.GetSize()); print(*im.GetOrigin()); print(*im.GetSpacing()); print(*im.GetDirection())
print(im.GetPixel(2, 1, 0), im.GetPixel(5, 3, 2)); print(im.GetPixelIDTypeAsString())
";

fn sitk_probe(path: &Path) -> Vec<String> {
    let script = format!(
        "import sys; sys.argv = ['x', r'{}']\n{SITK_PROBE}",
        path.display()
    );
    python(&script).lines().map(str::to_string).collect()
}

#[test]
fn simpleitk_and_pynrrd_open_our_volumes_with_the_right_geometry() {
    let volume = test_volume();
    let g = &volume.geometry;
    let dir = tempfile::tempdir().unwrap();
    for name in ["v.mha", "v.mhd", "v.nrrd", "v.nhdr"] {
        for compress in [false, true] {
            let path = dir.path().join(name);
            write_volume(&path, &volume, VolumeWriteOptions { compress }).unwrap();
            let lines = sitk_probe(&path);
            assert_eq!(numbers(&lines[0]), vec![6.0, 4.0, 3.0], "{name} size");
            let origin = numbers(&lines[1]);
            let spacing = numbers(&lines[2]);
            let direction = numbers(&lines[3]);
            for a in 0..3 {
                assert!(
                    (origin[a] - g.origin_mm[a]).abs() < 1e-12,
                    "{name} origin {origin:?}"
                );
                assert!(
                    (spacing[a] - g.spacing_mm[a]).abs() < 1e-12,
                    "{name} spacing {spacing:?}"
                );
                for b in 0..3 {
                    // ITK's direction is row-major with columns = axis directions, as ours.
                    assert!(
                        (direction[a * 3 + b] - g.direction[(a, b)]).abs() < 1e-12,
                        "{name} direction"
                    );
                }
            }
            let v = numbers(&lines[4]);
            assert_eq!(
                v,
                vec![
                    f64::from(volume.get(2, 1, 0).unwrap()),
                    f64::from(volume.get(5, 3, 2).unwrap())
                ]
            );
            assert_eq!(lines[5], "8-bit unsigned integer", "{name}");
        }
    }
    // pynrrd: header fields as ITK writes them, data indexed [x, y, z].
    let path = dir.path().join("v.nrrd");
    write_volume(&path, &volume, VolumeWriteOptions { compress: true }).unwrap();
    let out = python(&format!(
        r"
import nrrd, numpy as np
data, h = nrrd.read(r'{}')
print(h['space'])
print(*np.asarray(h['space directions']).ravel())
print(*np.asarray(h['space origin']))
print(*data.shape, data[2, 1, 0], data[5, 3, 2], data.dtype)
",
        path.display()
    ));
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines[0], "left-posterior-superior");
    let dirs = numbers(lines[1]);
    for axis in 0..3 {
        for c in 0..3 {
            let expected = g.direction[(c, axis)] * g.spacing_mm[axis];
            assert!(
                (dirs[axis * 3 + c] - expected).abs() < 1e-12,
                "space directions {dirs:?}"
            );
        }
    }
    let origin = numbers(lines[2]);
    assert!((Vector3::new(origin[0], origin[1], origin[2]) - g.origin_mm).norm() < 1e-12);
    assert_eq!(
        lines[3],
        format!(
            "6 4 3 {} {} uint8",
            volume.get(2, 1, 0).unwrap(),
            volume.get(5, 3, 2).unwrap()
        )
    );
}

/// A volume larger than one compression chunk (the writers compress chunks in parallel and join them
/// into one zlib or gzip stream): SimpleITK and pynrrd read every voxel back; the sum of the voxels
/// weighted by their index must match (one wrong or shifted byte changes it).
#[test]
fn simpleitk_and_pynrrd_read_volumes_of_many_compression_chunks() {
    let geometry =
        VolumeGeometry::new(Vector3::new(1.0, 2.0, 3.0), Vector3::repeat(0.2), [160, 150, 120]).unwrap();
    // Dark runs and noise, as a sweep's volume has, so the chunks compress unevenly.
    let voxels: Vec<u8> = (0..geometry.voxel_count())
        .map(|i| {
            if (i / 50_000) % 2 == 0 {
                0
            } else {
                ((i * 2_654_435_761) >> 13) as u8
            }
        })
        .collect();
    let expected: u64 = voxels
        .iter()
        .enumerate()
        .map(|(i, &v)| (i as u64 % 1000) * u64::from(v))
        .sum();
    let volume = Volume { geometry, voxels };
    let dir = tempfile::tempdir().unwrap();
    for (name, readers) in [("big.mha", 1), ("big.nrrd", 2)] {
        let path = dir.path().join(name);
        write_volume(&path, &volume, VolumeWriteOptions { compress: true }).unwrap();
        let out = python(&format!(
            r"
import numpy as np, SimpleITK as sitk
a = sitk.GetArrayFromImage(sitk.ReadImage(r'{0}')).ravel().astype(np.uint64)
print(int(((np.arange(a.size, dtype=np.uint64) % 1000) * a).sum()))
if r'{0}'.endswith('.nrrd'):
    import nrrd
    d, _ = nrrd.read(r'{0}', index_order='C')
    d = d.ravel().astype(np.uint64)
    print(int(((np.arange(d.size, dtype=np.uint64) % 1000) * d).sum()))
",
            path.display()
        ));
        for (reader, line) in ["SimpleITK", "pynrrd"].iter().zip(out.lines()) {
            assert_eq!(
                line.trim().parse::<u64>().unwrap(),
                expected,
                "{reader} reading {name}"
            );
        }
        assert_eq!(out.lines().count(), readers, "{name}");
    }
}

#[test]
fn we_read_what_simpleitk_writes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().display();
    // A short volume with a rotated direction, in both formats, compressed and not.
    python(&format!(
        r"
import SimpleITK as sitk, numpy as np
a = (np.arange(5*4*3, dtype=np.int16).reshape(3, 4, 5) * 11 - 100)
im = sitk.GetImageFromArray(a)
im.SetOrigin((1.5, -2.25, 3.0)); im.SetSpacing((0.5, 0.25, 2.0))
c, s = np.cos(0.3), np.sin(0.3)
im.SetDirection((c, -s, 0, s, c, 0, 0, 0, 1))
for n, z in (('s.mha', False), ('sz.mha', True), ('s.nrrd', False), ('sz.nrrd', True), ('s.mhd', True)):
    sitk.WriteImage(im, r'{d}/' + n, z)
"
    ));
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    for name in ["s.mha", "sz.mha", "s.nrrd", "sz.nrrd", "s.mhd"] {
        let path = dir.path().join(name);
        let v = read_scalar_volume(&path, &ReadLimits::default()).unwrap();
        assert_eq!(v.geometry.dims, [5, 4, 3], "{name}");
        assert!(
            (v.geometry.origin_mm - Vector3::new(1.5, -2.25, 3.0)).norm() < 1e-12,
            "{name}"
        );
        assert!(
            (v.geometry.spacing_mm - Vector3::new(0.5, 0.25, 2.0)).norm() < 1e-12,
            "{name}"
        );
        let expected = nalgebra::Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        assert!(
            (v.geometry.direction - expected).abs().max() < 1e-12,
            "{name} {}",
            v.geometry.direction
        );
        // numpy index [k, j, i] = (k*20 + j*5 + i) * 11 - 100
        for (i, j, k) in [(0, 0, 0), (4, 3, 2), (2, 1, 1)] {
            let expected = f64::from((k * 20 + j * 5 + i) * 11) - 100.0;
            assert_eq!(v.get(i, j, k), Some(expected), "{name} ({i},{j},{k})");
        }
        let u8v = read_volume(&path, &ReadLimits::default()).unwrap();
        assert_eq!(u8v.get(0, 0, 0), Some(0), "{name}: -100 clamps to 0");
    }
}

#[test]
fn simpleitk_reads_our_sequence_as_its_frames() {
    let mut seq = Sequence::new([4, 3]);
    for k in 0..3u8 {
        let pixels: Vec<u8> = (0..12).map(|i| i * 20 + k).collect();
        seq.frames.push(SequenceFrame::new(
            Some(GrayImage::new(4, 3, pixels).unwrap()),
            Some(f64::from(k)),
        ));
    }
    let dir = tempfile::tempdir().unwrap();
    for (name, compress) in [("s.igs.mha", true), ("s.igs.mhd", false)] {
        let path = dir.path().join(name);
        write_sequence(&path, &seq, compress).unwrap();
        let out = python(&format!(
            r"
import SimpleITK as sitk
im = sitk.ReadImage(r'{}')
print(*im.GetSize()); print(im.GetPixel(3, 2, 0), im.GetPixel(1, 0, 2))
",
            path.display()
        ));
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], "4 3 3", "{name}");
        assert_eq!(lines[1], format!("{} {}", 11 * 20, 20 + 2), "{name}");
    }
}

/// A sequence larger than one compression batch (the writer compresses the frames a batch of chunks at
/// a time on the thread pool and joins them into one zlib stream): SimpleITK reads every pixel back;
/// the sum of the pixels weighted by their index must match (one wrong or shifted byte changes it).
#[test]
fn simpleitk_reads_every_pixel_of_a_sequence_of_many_compression_batches() {
    let (width, height, frames) = (820u32, 616u32, 40u32);
    let mut seq = Sequence::new([width, height]);
    let mut expected = 0u64;
    let mut index = 0u64;
    for k in 0..frames {
        // A dark border and speckle, as ultrasound frames have, so the chunks compress unevenly.
        let pixels: Vec<u8> = (0..width * height)
            .map(|i| {
                let (x, y) = (i % width, i / width);
                if x < 100 || y < 50 {
                    0
                } else {
                    ((u64::from(i + k * 7919) * 2_654_435_761) >> 13) as u8
                }
            })
            .collect();
        for &p in &pixels {
            expected += (index % 1000) * u64::from(p);
            index += 1;
        }
        seq.frames.push(SequenceFrame::new(
            Some(GrayImage::new(width, height, pixels).unwrap()),
            Some(f64::from(k)),
        ));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("long.igs.mha");
    write_sequence(&path, &seq, true).unwrap();
    let out = python(&format!(
        r"
import numpy as np, SimpleITK as sitk
a = sitk.GetArrayFromImage(sitk.ReadImage(r'{}')).ravel().astype(np.uint64)
print(a.size, int(((np.arange(a.size, dtype=np.uint64) % 1000) * a).sum()))
",
        path.display()
    ));
    assert_eq!(out.trim(), format!("{index} {expected}"));
}
