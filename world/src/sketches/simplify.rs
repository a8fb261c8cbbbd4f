//! QuickDraw's simplified form: normalisation to the 0-255 scale and Ramer-Douglas-Peucker.

/// QuickDraw's simplified normalisation: minimum 0, uniformly scaled to a maximum of 255.
pub fn normalise_to_quickdraw(strokes: &mut [Vec<[f32; 2]>]) {
    let all = strokes.iter().flatten();
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for p in all {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let span = (x1 - x0).max(y1 - y0);
    if span.is_nan() || span <= 0.0 {
        return;
    }
    let k = 255.0 / span;
    for p in strokes.iter_mut().flatten() {
        *p = [(p[0] - x0) * k, (p[1] - y0) * k];
    }
}

/// Ramer-Douglas-Peucker simplification of one stroke.
pub fn rdp(pts: &[[f32; 2]], eps: f32) -> Vec<[f32; 2]> {
    if pts.len() < 3 {
        return pts.to_vec();
    }
    let mut keep = vec![false; pts.len()];
    keep[0] = true;
    keep[pts.len() - 1] = true;
    let mut stack = vec![(0, pts.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (pa, pb) = (pts[a], pts[b]);
        let (dx, dy) = (pb[0] - pa[0], pb[1] - pa[1]);
        let len = (dx * dx + dy * dy).sqrt();
        let (mut best, mut at) = (0.0, a);
        for (i, p) in pts.iter().enumerate().take(b).skip(a + 1) {
            let d = if len > 0.0 {
                ((p[0] - pa[0]) * dy - (p[1] - pa[1]) * dx).abs() / len
            } else {
                ((p[0] - pa[0]).powi(2) + (p[1] - pa[1]).powi(2)).sqrt()
            };
            if d > best {
                best = d;
                at = i;
            }
        }
        if best > eps {
            keep[at] = true;
            stack.push((a, at));
            stack.push((at, b));
        }
    }
    pts.iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(p, _)| *p)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rdp_reference_cases() {
        let line: Vec<[f32; 2]> = (0..10).map(|i| [i as f32, 0.0]).collect();
        assert_eq!(rdp(&line, 2.0), vec![[0.0, 0.0], [9.0, 0.0]]);
        let corner = vec![[0.0, 0.0], [5.0, 0.1], [10.0, 0.0], [10.0, 10.0]];
        assert_eq!(
            rdp(&corner, 2.0),
            vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]
        );
    }
}
