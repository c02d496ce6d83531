//! Procedural surface textures of the synthetic room, rasterised once per face from the seed: fractal
//! value noise between two colours, an optional checker / stripe / grid layer, blobs (discs,
//! rectangles, rings) at scales from 1 to 25 cm, and blocks of printed-text-like glyphs. Corners and
//! blobs at several scales give keypoint detectors many stable points at 160x120 .. 640x480.

use crate::util::rng::Rng;

/// Texel edge length in metres.
pub const TEXEL: f64 = 0.005;

/// A 5x7 bitmap font of random glyphs (one u64 of 35 bits each), shared by a room.
#[derive(Clone, Debug)]
pub struct GlyphFont {
    glyphs: Vec<u64>,
}

impl GlyphFont {
    /// 40 random glyphs with 35-60 % ink, each with at least one inked pixel per column.
    pub fn new(rng: &mut Rng) -> Self {
        let mut glyphs = Vec::with_capacity(40);
        while glyphs.len() < 40 {
            let g = rng.next_u64() & ((1u64 << 35) - 1);
            let ink = g.count_ones();
            let cols_ok = (0..5).all(|c| (0..7).any(|r| g >> (r * 5 + c) & 1 == 1));
            if (12..=21).contains(&ink) && cols_ok {
                glyphs.push(g);
            }
        }
        GlyphFont { glyphs }
    }

    fn ink(&self, glyph: usize, col: usize, row: usize) -> bool {
        self.glyphs[glyph % self.glyphs.len()] >> (row * 5 + col) & 1 == 1
    }
}

/// An RGB texture (albedo in [0, 1], stored as u8), `width x height` texels of [`TEXEL`] metres.
/// The fields are private: `texels` holds exactly `width x height` values.
#[derive(Clone, Debug)]
pub struct Texture {
    width: usize,
    height: usize,
    texels: Vec<[u8; 3]>,
}

fn hash2(seed: u64, x: i64, y: i64) -> f64 {
    let mut h = seed ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^= (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h = (h ^ (h >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 29)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 32;
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Value noise in [0, 1] with smoothstep interpolation between lattice values.
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let (fx, fy) = (x - xf, y - yf);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let a = hash2(seed, ix, iy);
    let b = hash2(seed, ix + 1, iy);
    let c = hash2(seed, ix, iy + 1);
    let d = hash2(seed, ix + 1, iy + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

fn random_colour(rng: &mut Rng) -> [f64; 3] {
    [rng.uniform(), rng.uniform(), rng.uniform()]
}

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

impl Texture {
    /// Rasterises a texture for a face of `w_m x h_m` metres from `rng` (one stream per face).
    pub fn generate(w_m: f64, h_m: f64, rng: &mut Rng, font: &GlyphFont) -> Self {
        let width = ((w_m / TEXEL).ceil() as usize).max(2) + 1;
        let height = ((h_m / TEXEL).ceil() as usize).max(2) + 1;
        let mut buf = vec![[0.0f64; 3]; width * height];
        // base: fractal value noise (periods 40, 12, 4 cm) between two colours
        let c0 = random_colour(rng);
        let c1 = random_colour(rng);
        let nseed = rng.next_u64();
        for j in 0..height {
            for i in 0..width {
                let (x, y) = (i as f64 * TEXEL, j as f64 * TEXEL);
                let n = 0.55 * value_noise(nseed, x / 0.40, y / 0.40)
                    + 0.30 * value_noise(nseed ^ 1, x / 0.12, y / 0.12)
                    + 0.15 * value_noise(nseed ^ 2, x / 0.04, y / 0.04);
                buf[j * width + i] = lerp3(c0, c1, n);
            }
        }
        // regular layer
        let kind = rng.below(4);
        let period = rng.uniform_range(0.04, 0.16);
        let angle = rng.uniform_range(0.0, std::f64::consts::PI);
        let (ca, sa) = (angle.cos(), angle.sin());
        let lc = random_colour(rng);
        if kind > 0 {
            for j in 0..height {
                for i in 0..width {
                    let (x, y) = (i as f64 * TEXEL, j as f64 * TEXEL);
                    let on = match kind {
                        1 => ((x / period).floor() as i64 + (y / period).floor() as i64) % 2 == 0,
                        2 => ((x * ca + y * sa) / period).rem_euclid(1.0) < 0.35,
                        _ => {
                            (x / period).rem_euclid(1.0) < 0.12
                                || (y / period).rem_euclid(1.0) < 0.12
                        }
                    };
                    if on {
                        let p = &mut buf[j * width + i];
                        *p = lerp3(*p, lc, 0.55);
                    }
                }
            }
        }
        let area = w_m * h_m;
        // blobs at several scales
        let n_blobs = (area * 45.0).ceil() as usize + 2;
        for _ in 0..n_blobs {
            let scale = [0.012, 0.03, 0.07, 0.15][rng.below(4)] * rng.uniform_range(0.7, 1.6);
            let (cx, cy) = (rng.uniform() * w_m, rng.uniform() * h_m);
            let col = random_colour(rng);
            let shape = rng.below(3);
            let (hw, hh) = (
                scale * rng.uniform_range(0.5, 1.5),
                scale * rng.uniform_range(0.5, 1.5),
            );
            let r = hw.max(hh);
            let (i0, i1) = (
                ((cx - r) / TEXEL).floor().max(0.0) as usize,
                ((cx + r) / TEXEL).ceil() as usize,
            );
            let (j0, j1) = (
                ((cy - r) / TEXEL).floor().max(0.0) as usize,
                ((cy + r) / TEXEL).ceil() as usize,
            );
            for j in j0..j1.min(height) {
                for i in i0..i1.min(width) {
                    let (dx, dy) = (i as f64 * TEXEL - cx, j as f64 * TEXEL - cy);
                    let inside = match shape {
                        0 => dx * dx + dy * dy <= hw * hw,
                        1 => dx.abs() <= hw && dy.abs() <= hh,
                        _ => {
                            let d2 = dx * dx + dy * dy;
                            d2 <= hw * hw && d2 >= 0.36 * hw * hw
                        }
                    };
                    if inside {
                        buf[j * width + i] = col;
                    }
                }
            }
        }
        // printed-text-like blocks: dark glyphs on a light label
        let n_text = (area * 5.0).ceil() as usize;
        for _ in 0..n_text {
            let ch = rng.uniform_range(0.012, 0.05); // glyph height
            let cw = ch * 5.0 / 7.0;
            let cols = 3 + rng.below(10);
            let rows = 1 + rng.below(4);
            let (bw, bh) = (
                cols as f64 * cw * 1.3 + cw,
                rows as f64 * ch * 1.5 + ch * 0.5,
            );
            let (x0, y0) = (
                rng.uniform() * (w_m - bw).max(0.0),
                rng.uniform() * (h_m - bh).max(0.0),
            );
            let paper = lerp3([0.92, 0.9, 0.85], random_colour(rng), 0.15);
            let ink = lerp3([0.05, 0.05, 0.08], random_colour(rng), 0.2);
            let text: Vec<usize> = (0..rows * cols).map(|_| rng.below(48)).collect();
            let (i0, i1) = ((x0 / TEXEL) as usize, ((x0 + bw) / TEXEL).ceil() as usize);
            let (j0, j1) = ((y0 / TEXEL) as usize, ((y0 + bh) / TEXEL).ceil() as usize);
            for j in j0..j1.min(height) {
                for i in i0..i1.min(width) {
                    let (x, y) = (
                        i as f64 * TEXEL - x0 - cw * 0.5,
                        j as f64 * TEXEL - y0 - ch * 0.25,
                    );
                    let mut c = paper;
                    if x >= 0.0 && y >= 0.0 {
                        let (ci, ri) = ((x / (cw * 1.3)) as usize, (y / (ch * 1.5)) as usize);
                        let (fx, fy) = (x - ci as f64 * cw * 1.3, y - ri as f64 * ch * 1.5);
                        if ci < cols && ri < rows && fx < cw && fy < ch {
                            let g = text[ri * cols + ci];
                            // indices >= 40 are spaces
                            if g < 40 {
                                let (gc, gr) = ((fx / cw * 5.0) as usize, (fy / ch * 7.0) as usize);
                                if font.ink(g, gc.min(4), gr.min(6)) {
                                    c = ink;
                                }
                            }
                        }
                    }
                    buf[j * width + i] = c;
                }
            }
        }
        let texels = buf
            .iter()
            .map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
            .collect();
        Texture {
            width,
            height,
            texels,
        }
    }

    /// A uniform mid-grey texture.
    pub fn flat(width: usize, height: usize) -> Self {
        Texture {
            width,
            height,
            texels: vec![[128; 3]; width * height],
        }
    }

    /// Width in texels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in texels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bilinear albedo at (s, t) metres from the face's corner, clamped at the border.
    pub fn sample(&self, s: f64, t: f64) -> [f64; 3] {
        let x = (s / TEXEL).clamp(0.0, (self.width - 1) as f64);
        let y = (t / TEXEL).clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |i: usize, j: usize, c: usize| self.texels[j * self.width + i][c] as f64;
        let mut out = [0.0; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let top = at(x0, y0, c) + (at(x1, y0, c) - at(x0, y0, c)) * fx;
            let bot = at(x0, y1, c) + (at(x1, y1, c) - at(x0, y1, c)) * fx;
            *o = (top + (bot - top) * fy) / 255.0;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textures_are_deterministic_and_varied() {
        let font = GlyphFont::new(&mut Rng::new(1));
        let a = Texture::generate(0.5, 0.4, &mut Rng::new(2), &font);
        let b = Texture::generate(0.5, 0.4, &mut Rng::new(2), &font);
        assert_eq!(a.texels, b.texels);
        let c = Texture::generate(0.5, 0.4, &mut Rng::new(3), &font);
        assert_ne!(a.texels, c.texels);
        assert_eq!((a.width, a.height), (101, 81));
        // contrast: many distinct values and a wide luminance range
        let lum: Vec<f64> = a
            .texels
            .iter()
            .map(|p| p.iter().map(|&v| v as f64).sum::<f64>())
            .collect();
        let (lo, hi) = lum
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(hi - lo > 200.0, "{lo} {hi}");
        let s = a.sample(0.1, 0.2);
        assert!(s.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(a.sample(0.0, 0.0), a.texels[0].map(|v| v as f64 / 255.0));
    }
}
