//! Connected-component labelling of a binary image (thesis 5.1.3, "Labeling").
//!
//! The thesis uses Chang, Chen and Lu's contour-tracing labeller. This is a different,
//! linear-time algorithm that yields the same components: the image's runs (maximal
//! horizontal stretches of foreground pixels) are merged with union-find whenever two runs on
//! adjacent rows touch in the 8-neighbourhood (their column spans overlap or meet at a
//! corner). Two foreground pixels end in the same component exactly when a path of
//! 8-adjacent foreground pixels joins them, which is the component Chang-Chen-Lu traces (they
//! label 8-connected foreground; their contours also find holes, which the detector does not
//! need). `tests::runs_give_the_components_a_flood_fill_gives` checks this against a
//! breadth-first flood fill on thousands of random images, and the Python tests against
//! OpenCV's `connectedComponentsWithStats` (8-connectivity) on real frames.
//!
//! Each component comes with its area, bounding box and centroid (pixel centres at integer
//! coordinates, OpenCV's convention), in the order of its first pixel in row-major order.

/// One connected component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component {
    /// Pixels.
    pub area: u32,
    /// Bounding box: leftmost column, top row, rightmost column, bottom row (inclusive).
    pub bounds: [u32; 4],
    /// Mean column and row of its pixels.
    pub centroid_px: [f64; 2],
}

#[derive(Clone, Copy)]
struct Run {
    row: u32,
    start: u32,
    /// One past the last column.
    end: u32,
}

/// Reusable buffers for labelling frame after frame.
#[derive(Default)]
pub struct Labeller {
    runs: Vec<Run>,
    parent: Vec<u32>,
    slot: Vec<u32>,
}

impl Labeller {
    fn find(&mut self, mut i: u32) -> u32 {
        while self.parent[i as usize] != i {
            let p = self.parent[i as usize];
            self.parent[i as usize] = self.parent[p as usize];
            i = p;
        }
        i
    }

    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        // The earlier run is the root, so a component's root is its first run.
        if ra < rb {
            self.parent[rb as usize] = ra;
        } else if rb < ra {
            self.parent[ra as usize] = rb;
        }
    }

    /// The runs of `binary` (non-zero is foreground), `width` pixels a row.
    fn collect_runs(&mut self, binary: &[u8], width: usize) {
        self.runs.clear();
        for (row, line) in binary.chunks_exact(width).enumerate() {
            let mut x = 0;
            while x < width {
                match line[x..].iter().position(|&p| p != 0) {
                    None => break,
                    Some(s) => {
                        let start = x + s;
                        let len = line[start..].iter().position(|&p| p == 0).unwrap_or(width - start);
                        self.runs.push(Run { row: row as u32, start: start as u32, end: (start + len) as u32 });
                        x = start + len;
                    }
                }
            }
        }
    }

    /// The 8-connected components of a `width`-wide row-major binary image.
    pub fn label(&mut self, binary: &[u8], width: usize) -> Vec<Component> {
        if width == 0 {
            return Vec::new();
        }
        self.collect_runs(binary, width);
        let n = self.runs.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        // Runs come sorted by row then column: walk the previous row's runs alongside, with
        // a pointer that only moves forward (linear in the number of runs).
        let (mut row_start, mut prev, mut ptr) = (0usize, 0..0, 0usize);
        for i in 0..n {
            let r = self.runs[i];
            if i == 0 || self.runs[i - 1].row != r.row {
                let adjacent = i > 0 && self.runs[i - 1].row + 1 == r.row;
                prev = if adjacent { row_start..i } else { i..i };
                (row_start, ptr) = (i, prev.start);
            }
            while ptr < prev.end && self.runs[ptr].end < r.start {
                ptr += 1;
            }
            // 8-connected: the spans overlap or touch at a corner (ends are exclusive).
            let mut j = ptr;
            while j < prev.end && self.runs[j].start <= r.end {
                self.union(i as u32, j as u32);
                j += 1;
            }
        }
        self.components()
    }

    fn components(&mut self) -> Vec<Component> {
        struct Acc {
            area: u64,
            bounds: [u32; 4],
            sx: u64,
            sy: u64,
        }
        let n = self.runs.len();
        self.slot.clear();
        self.slot.resize(n, u32::MAX);
        let mut acc: Vec<Acc> = Vec::new();
        for i in 0..n {
            let root = self.find(i as u32) as usize;
            if self.slot[root] == u32::MAX {
                self.slot[root] = acc.len() as u32;
                acc.push(Acc { area: 0, bounds: [u32::MAX, u32::MAX, 0, 0], sx: 0, sy: 0 });
            }
            let r = self.runs[i];
            let a = &mut acc[self.slot[root] as usize];
            let len = (r.end - r.start) as u64;
            a.area += len;
            a.sx += r.start as u64 * len + len * (len - 1) / 2;
            a.sy += r.row as u64 * len;
            a.bounds =
                [a.bounds[0].min(r.start), a.bounds[1].min(r.row), a.bounds[2].max(r.end - 1), a.bounds[3].max(r.row)];
        }
        acc.into_iter()
            .map(|a| Component {
                area: a.area as u32,
                bounds: a.bounds,
                centroid_px: [a.sx as f64 / a.area as f64, a.sy as f64 / a.area as f64],
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A breadth-first flood fill over the 8-neighbourhood: the reference.
    fn flood(binary: &[u8], w: usize) -> Vec<(u32, [u32; 4])> {
        let h = binary.len() / w;
        let mut seen = vec![false; binary.len()];
        let mut out = Vec::new();
        for start in 0..binary.len() {
            if binary[start] == 0 || seen[start] {
                continue;
            }
            seen[start] = true;
            let mut q = VecDeque::from([start]);
            let (mut area, mut b) = (0u32, [u32::MAX, u32::MAX, 0, 0]);
            while let Some(p) = q.pop_front() {
                let (x, y) = ((p % w) as i64, (p / w) as i64);
                area += 1;
                b = [b[0].min(x as u32), b[1].min(y as u32), b[2].max(x as u32), b[3].max(y as u32)];
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                            let k = ny as usize * w + nx as usize;
                            if binary[k] != 0 && !seen[k] {
                                seen[k] = true;
                                q.push_back(k);
                            }
                        }
                    }
                }
            }
            out.push((area, b));
        }
        out
    }

    #[test]
    fn runs_give_the_components_a_flood_fill_gives() {
        // A small xorshift: thousands of random images of several sizes and densities.
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut l = Labeller::default();
        for case in 0..3000 {
            let w = 1 + (next() % 23) as usize;
            let h = 1 + (next() % 19) as usize;
            let density = (case % 7 + 1) as u64;
            let img: Vec<u8> = (0..w * h).map(|_| u8::from(next() % 8 < density)).collect();
            let got: Vec<(u32, [u32; 4])> = l.label(&img, w).iter().map(|c| (c.area, c.bounds)).collect();
            assert_eq!(got, flood(&img, w), "case {case}: {w}x{h}");
        }
    }

    #[test]
    fn diagonal_neighbours_join_and_centroids_are_pixel_means() {
        #[rustfmt::skip]
        let img = [
            1, 0, 0, 0, 1,
            0, 1, 0, 1, 0,
            0, 0, 0, 0, 0,
            1, 1, 1, 0, 0,
        ];
        let c = Labeller::default().label(&img, 5);
        assert_eq!(c.len(), 3);
        assert_eq!((c[0].area, c[0].bounds), (2, [0, 0, 1, 1]));
        assert_eq!((c[1].area, c[1].bounds), (2, [3, 0, 4, 1]));
        assert_eq!(c[2].centroid_px, [1.0, 3.0]);
        assert!(Labeller::default().label(&[], 0).is_empty());
    }
}
