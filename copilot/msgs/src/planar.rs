//! Plane geometry in north, east metres: a point against a segment and a polygon (simple,
//! either winding). What the scenario's drift check and the copilot's keep-out zones share.

/// A point, north and east, m.
pub type Point = [f64; 2];

/// Distance from `p` to the segment `a`-`b`, and where along it (0..1) the nearest point is.
pub fn to_segment(p: Point, a: Point, b: Point) -> (f64, f64) {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let u = if len2 > 0.0 { (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ((p[0] - a[0] - u * d[0]).hypot(p[1] - a[1] - u * d[1]), u)
}

/// `p` inside the polygon (even-odd rule; none inside one of fewer than 3 vertices).
pub fn in_polygon(p: Point, poly: &[Point]) -> bool {
    let mut inside = false;
    for (i, a) in poly.iter().enumerate() {
        let b = poly[(i + 1) % poly.len()];
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]) {
            inside = !inside;
        }
    }
    inside
}

/// Distance from `p` to the polygon's boundary, 0 inside it (infinite for no vertices).
pub fn to_polygon(p: Point, poly: &[Point]) -> f64 {
    if in_polygon(p, poly) {
        return 0.0;
    }
    (0..poly.len()).map(|i| to_segment(p, poly[i], poly[(i + 1) % poly.len()]).0).fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L-shaped (concave) footprint: inside its arms, outside its notch, and distances
    /// to its edges and corners.
    #[test]
    fn a_point_against_a_concave_polygon() {
        let l = [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]];
        assert!(in_polygon([2.0, 8.0], &l) && in_polygon([8.0, 2.0], &l));
        assert!(!in_polygon([8.0, 8.0], &l), "the notch");
        assert_eq!(to_polygon([2.0, 2.0], &l), 0.0);
        assert!((to_polygon([8.0, 8.0], &l) - 4.0).abs() < 1e-12, "to the notch's inner edges");
        assert!((to_polygon([13.0, 8.0], &l) - 5.0).abs() < 1e-12, "to the corner (10, 4)");
        assert_eq!(to_segment([5.0, 3.0], [0.0, 0.0], [10.0, 0.0]), (3.0, 0.5));
        assert!(!in_polygon([1.0, 1.0], &l[..2]) && to_polygon([1.0, 1.0], &[]).is_infinite());
    }
}
