//! Dark regions of a frame: 4-connected components with the statistics the lumen tests need, the
//! refinement of a region's edge on the unsmoothed frame, and hole filling.

/// A 4-connected region of pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Its pixels (row-major indices), in discovery order.
    pub pixels: Vec<usize>,
    /// Whether a pixel lies on the image border or next to a pixel without signal: such a region is
    /// not enclosed by tissue (the black of an uncoupled column, of the space below the block, or a
    /// lumen cut by the image edge).
    pub open: bool,
}

/// Moments of a region, in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Pixels.
    pub area_px: usize,
    /// Area, mm².
    pub area_mm2: f64,
    /// Centroid (column, row), pixels.
    pub centroid_px: [f64; 2],
    /// Minor over major axis of the ellipse of the same second moments (1 for a disc).
    pub axis_ratio: f64,
    /// Area over the area of the ellipse of the same second moments (1 for a filled ellipse, lower for
    /// crescents, rings and branching shapes).
    pub ellipse_fill: f64,
}

/// The 4-connected components of `candidate` pixels; `visited` and `stack` are scratch.
pub fn components(
    candidate: &[bool],
    signal: &[bool],
    width: usize,
    height: usize,
    visited: &mut Vec<bool>,
    stack: &mut Vec<usize>,
) -> Vec<Region> {
    let n = width * height;
    visited.clear();
    visited.resize(n, false);
    let mut regions = Vec::new();
    for start in 0..n {
        if !candidate[start] || visited[start] {
            continue;
        }
        visited[start] = true;
        stack.clear();
        stack.push(start);
        let mut pixels = Vec::new();
        let mut open = false;
        while let Some(i) = stack.pop() {
            pixels.push(i);
            let (column, row) = (i % width, i / width);
            if column == 0 || row == 0 || column + 1 == width || row + 1 == height {
                open = true;
            }
            for j in neighbours(column, row, width, height).into_iter().flatten() {
                if !signal[j] {
                    open = true;
                } else if candidate[j] && !visited[j] {
                    visited[j] = true;
                    stack.push(j);
                }
            }
        }
        regions.push(Region { pixels, open });
    }
    regions
}

/// The 4-neighbours of a pixel that lie in the image.
fn neighbours(column: usize, row: usize, width: usize, height: usize) -> [Option<usize>; 4] {
    let i = row * width + column;
    [
        (column > 0).then(|| i - 1),
        (column + 1 < width).then(|| i + 1),
        (row > 0).then(|| i - width),
        (row + 1 < height).then(|| i + width),
    ]
}

/// A window of the frame: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Window {
    fn around(pixels: &[usize], width: usize, height: usize, margin: [usize; 2]) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for &i in pixels {
            let (x, y) = (i % width, i / width);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x + 1);
            y1 = y1.max(y + 1);
        }
        Self {
            x0: x0.min(x1).saturating_sub(margin[0]),
            y0: y0.min(y1).saturating_sub(margin[1]),
            x1: (x1 + margin[0]).min(width),
            y1: (y1 + margin[1]).min(height),
        }
    }

    fn width(self) -> usize {
        self.x1 - self.x0
    }

    fn height(self) -> usize {
        self.y1 - self.y0
    }

    /// The window index of a frame index inside the window.
    fn local(self, i: usize, width: usize) -> Option<usize> {
        let (x, y) = (i % width, i / width);
        (x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1)
            .then(|| (y - self.y0) * self.width() + (x - self.x0))
    }

    fn global(self, local: usize, width: usize) -> usize {
        let w = self.width();
        (self.y0 + local / w) * width + self.x0 + local % w
    }
}

/// The region's edge placed on the unsmoothed frame: the box blur that found the core moves a dark
/// region's edge inwards by up to the blur radius, so the core is grown, within `reach_px` (column,
/// row) of it, into connected signal pixels whose own grey level is below `threshold`; then its holes
/// (bright speckle inside the lumen) are filled. Returns the refined pixels (row-major indices, sorted)
/// and whether the grown region reaches the border or a pixel without signal.
pub fn refine_edge(
    core: &[usize],
    pixels: &[u8],
    signal: &[bool],
    width: usize,
    height: usize,
    threshold: f64,
    reach_px: [usize; 2],
) -> (Vec<usize>, bool) {
    if core.is_empty() {
        return (Vec::new(), false);
    }
    // One pixel beyond the reach so that the hole filling sees a closed outside ring.
    let window = Window::around(core, width, height, [reach_px[0] + 1, reach_px[1] + 1]);
    let (w, h) = (window.width(), window.height());
    // Pixels within reach of the core: a separable (Chebyshev) dilation of the core.
    let mut in_core = vec![false; w * h];
    for &i in core {
        if let Some(l) = window.local(i, width) {
            in_core[l] = true;
        }
    }
    let reachable = dilate(&in_core, w, h, reach_px);
    let mut region = vec![false; w * h];
    let mut stack: Vec<usize> = Vec::with_capacity(core.len());
    for (l, &c) in in_core.iter().enumerate() {
        if c {
            region[l] = true;
            stack.push(l);
        }
    }
    let mut open = false;
    while let Some(l) = stack.pop() {
        let i = window.global(l, width);
        let (column, row) = (i % width, i / width);
        if column == 0 || row == 0 || column + 1 == width || row + 1 == height {
            open = true;
        }
        for j in neighbours(column, row, width, height).into_iter().flatten() {
            if !signal[j] {
                open = true;
                continue;
            }
            let Some(lj) = window.local(j, width) else {
                continue;
            };
            if !region[lj] && reachable[lj] && f64::from(pixels[j]) < threshold {
                region[lj] = true;
                stack.push(lj);
            }
        }
    }
    fill_holes(&mut region, w, h);
    let refined = region
        .iter()
        .enumerate()
        .filter(|(_, inside)| **inside)
        .map(|(l, _)| window.global(l, width))
        .collect();
    (refined, open)
}

/// Chebyshev dilation by `radius_px` (column, row): a separable max filter of a binary image.
fn dilate(mask: &[bool], w: usize, h: usize, radius_px: [usize; 2]) -> Vec<bool> {
    let mut across = vec![false; w * h];
    for y in 0..h {
        let line = &mask[y * w..(y + 1) * w];
        let mut last_set: Option<usize> = None;
        // Forward pass: distance to the nearest set pixel on the left; backward: on the right.
        for x in 0..w {
            if line[x] {
                last_set = Some(x);
            }
            across[y * w + x] = last_set.is_some_and(|s| x - s <= radius_px[0]);
        }
        last_set = None;
        for x in (0..w).rev() {
            if line[x] {
                last_set = Some(x);
            }
            if last_set.is_some_and(|s| s - x <= radius_px[0]) {
                across[y * w + x] = true;
            }
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut last_set: Option<usize> = None;
        for y in 0..h {
            if across[y * w + x] {
                last_set = Some(y);
            }
            out[y * w + x] = last_set.is_some_and(|s| y - s <= radius_px[1]);
        }
        last_set = None;
        for y in (0..h).rev() {
            if across[y * w + x] {
                last_set = Some(y);
            }
            if last_set.is_some_and(|s| s - y <= radius_px[1]) {
                out[y * w + x] = true;
            }
        }
    }
    out
}

/// Sets every pixel that the window's border cannot reach through unset pixels (4-connected).
pub fn fill_holes(mask: &mut [bool], w: usize, h: usize) {
    if w == 0 || h == 0 || mask.len() != w * h {
        return;
    }
    let mut outside = vec![false; w * h];
    let mut stack = Vec::new();
    let seed = |i: usize, outside: &mut Vec<bool>, stack: &mut Vec<usize>| {
        if !mask[i] && !outside[i] {
            outside[i] = true;
            stack.push(i);
        }
    };
    for x in 0..w {
        seed(x, &mut outside, &mut stack);
        seed((h - 1) * w + x, &mut outside, &mut stack);
    }
    for y in 0..h {
        seed(y * w, &mut outside, &mut stack);
        seed(y * w + w - 1, &mut outside, &mut stack);
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        for j in neighbours(x, y, w, h).into_iter().flatten() {
            if !mask[j] && !outside[j] {
                outside[j] = true;
                stack.push(j);
            }
        }
    }
    for (m, o) in mask.iter_mut().zip(&outside) {
        *m = !*o;
    }
}

/// Area, centroid and second-moment shape of a set of pixels with `pixel_mm` (column, row) spacing.
pub fn shape(pixels: &[usize], width: usize, pixel_mm: [f64; 2]) -> Shape {
    let n = pixels.len();
    if n == 0 || width == 0 {
        return Shape {
            area_px: 0,
            area_mm2: 0.0,
            centroid_px: [0.0, 0.0],
            axis_ratio: 0.0,
            ellipse_fill: 0.0,
        };
    }
    let (mut sx, mut sy) = (0.0, 0.0);
    for &i in pixels {
        sx += (i % width) as f64;
        sy += (i / width) as f64;
    }
    let count = n as f64;
    let (cx, cy) = (sx / count, sy / count);
    let (mut xx, mut yy, mut xy) = (0.0, 0.0, 0.0);
    for &i in pixels {
        let dx = ((i % width) as f64 - cx) * pixel_mm[0];
        let dy = ((i / width) as f64 - cy) * pixel_mm[1];
        xx += dx * dx;
        yy += dy * dy;
        xy += dx * dy;
    }
    // A pixel is a square, not a point: its own second moment (s² / 12 per axis) keeps a one-pixel
    // region from having a zero-area ellipse.
    let xx = xx / count + pixel_mm[0] * pixel_mm[0] / 12.0;
    let yy = yy / count + pixel_mm[1] * pixel_mm[1] / 12.0;
    let xy = xy / count;
    let mean = 0.5 * (xx + yy);
    let spread = (0.25 * (xx - yy) * (xx - yy) + xy * xy).sqrt();
    let (major, minor) = (mean + spread, (mean - spread).max(0.0));
    let area_mm2 = count * pixel_mm[0] * pixel_mm[1];
    // A uniform ellipse with semi-axes a, b has variances a²/4 and b²/4 along its axes, so the ellipse
    // of the same moments has area 4 pi sqrt(major * minor).
    let ellipse_area = 4.0 * std::f64::consts::PI * (major * minor).sqrt();
    Shape {
        area_px: n,
        area_mm2,
        centroid_px: [cx, cy],
        axis_ratio: if major > 0.0 { (minor / major).sqrt() } else { 0.0 },
        ellipse_fill: if ellipse_area > 0.0 {
            area_mm2 / ellipse_area
        } else {
            0.0
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(width: usize, height: usize, centre: [f64; 2], radius: f64) -> Vec<bool> {
        (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64, (i / width) as f64);
                (x - centre[0]).hypot(y - centre[1]) < radius
            })
            .collect()
    }

    #[test]
    fn a_disc_is_a_full_round_ellipse_and_a_ring_is_not() {
        let (w, h) = (60, 60);
        // Off the lattice, so that the pixel count follows the area (Gauss's circle problem).
        let full = disc(w, h, [30.3, 29.6], 12.0);
        let pixels: Vec<usize> = (0..w * h).filter(|&i| full[i]).collect();
        let s = shape(&pixels, w, [0.25, 0.25]);
        let expected_mm2 = std::f64::consts::PI * 9.0;
        assert!(
            (s.area_mm2 - expected_mm2).abs() < 0.02 * expected_mm2,
            "area {}",
            s.area_mm2
        );
        assert!((s.centroid_px[0] - 30.3).abs() < 0.05 && (s.centroid_px[1] - 29.6).abs() < 0.05);
        assert!(s.axis_ratio > 0.98 && s.ellipse_fill > 0.97, "{s:?}");
        let inner = disc(w, h, [30.3, 29.6], 9.0);
        let ring: Vec<usize> = (0..w * h).filter(|&i| full[i] && !inner[i]).collect();
        let r = shape(&ring, w, [0.25, 0.25]);
        assert!(r.ellipse_fill < 0.5, "ring fill {}", r.ellipse_fill);
    }

    #[test]
    fn holes_are_filled_and_the_outside_is_not() {
        let (w, h) = (40, 40);
        let full = disc(w, h, [20.0, 20.0], 10.0);
        let hole = disc(w, h, [22.0, 18.0], 3.0);
        let mut mask: Vec<bool> = full.iter().zip(&hole).map(|(f, o)| *f && !*o).collect();
        fill_holes(&mut mask, w, h);
        let wrong = mask.iter().zip(&full).filter(|(a, b)| a != b).count();
        assert_eq!(wrong, 0, "{wrong} pixels differ from the filled disc");
    }

    #[test]
    fn components_touching_the_border_or_the_no_signal_area_are_open() {
        let (w, h) = (20, 10);
        let mut candidate = vec![false; w * h];
        let signal: Vec<bool> = (0..w * h).map(|i| i % w < 15).collect();
        // An enclosed 3x3 block, a block on the top border, a block next to the no-signal columns.
        for (x0, y0) in [(3, 3), (9, 0), (12, 5)] {
            for y in y0..y0 + 3 {
                for x in x0..x0 + 3 {
                    candidate[y * w + x] = true;
                }
            }
        }
        let regions = components(&candidate, &signal, w, h, &mut Vec::new(), &mut Vec::new());
        let open: Vec<(usize, bool)> = regions.iter().map(|r| (r.pixels.len(), r.open)).collect();
        assert_eq!(open, vec![(9, true), (9, false), (9, true)]);
    }
}
