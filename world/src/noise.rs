//! Deterministic hash noise for textures and sensor noise: no RNG state, so any pixel or texel can be
//! evaluated in any order and the output depends only on the seed.

/// A 64-bit mix (splitmix64's finaliser).
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from a seed and two integer coordinates.
pub fn hash01(seed: u64, x: i64, y: i64) -> f32 {
    let h =
        mix64(seed ^ mix64((x as u64).wrapping_mul(0x1000_0000_01B3) ^ (y as u64).rotate_left(32)));
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Approximately standard normal (sum of three uniforms, variance matched).
pub fn hash_gauss(seed: u64, x: i64, y: i64) -> f32 {
    let s = hash01(seed, x, y) + hash01(seed ^ 0xA5A5, x, y) + hash01(seed ^ 0x5A5A_5A5A, x, y);
    (s - 1.5) * 2.0
}

/// Smooth value noise in [0, 1) with unit feature size.
pub fn value_noise(seed: u64, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let a = hash01(seed, ix, iy);
    let b = hash01(seed, ix + 1, iy);
    let c = hash01(seed, ix, iy + 1);
    let d = hash01(seed, ix + 1, iy + 1);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Three octaves of value noise, in [0, 1).
pub fn fbm(seed: u64, x: f32, y: f32) -> f32 {
    0.57 * value_noise(seed, x, y)
        + 0.29 * value_noise(seed ^ 1, 2.0 * x, 2.0 * y)
        + 0.14 * value_noise(seed ^ 2, 4.0 * x, 4.0 * y)
}

/// HSV (h in degrees, s and v in [0, 1]) to linear RGB in [0, 1].
pub fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h = h.rem_euclid(360.0) / 60.0;
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_deterministic() {
        let mut sum = 0.0;
        for i in 0..1000 {
            let x = i as f32 * 0.37;
            let n = value_noise(7, x, -x * 0.5);
            assert!((0.0..1.0).contains(&n));
            assert_eq!(n, value_noise(7, x, -x * 0.5));
            sum += hash01(3, i, 2 * i);
        }
        // A uniform hash has mean 0.5.
        assert!((sum / 1000.0 - 0.5).abs() < 0.05);
    }

    #[test]
    fn hsv_primaries() {
        let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(close(hsv(0.0, 1.0, 1.0), [1.0, 0.0, 0.0]));
        assert!(close(hsv(120.0, 1.0, 1.0), [0.0, 1.0, 0.0]));
        assert!(close(hsv(240.0, 1.0, 0.5), [0.0, 0.0, 0.5]));
        assert!(close(hsv(30.0, 0.0, 0.3), [0.3, 0.3, 0.3]));
    }
}
