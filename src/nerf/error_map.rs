//! Where a training step draws its rays: an error map over the training pixels, as Instant-NGP
//! keeps one (Müller et al. 2022, appendix on NeRF training: rays drawn in proportion to a running
//! per-pixel loss). Stage before: the dataset's views (their sizes); after: `trainer`'s batches.
//!
//! The pixels of every training view are grouped into square tiles of `tile` pixels a side (the
//! last row and column of tiles may be smaller). Each tile keeps an exponential moving average of
//! the squared colour error (summed over the three channels, the dataset's normalised scale) of
//! the rays drawn in it; a tile no ray has reached yet counts at the mean of those that were. A
//! share `share` of a step's rays picks a tile with probability ∝ its error × its pixel count and
//! a pixel in it uniformly, the rest a pixel uniformly over all N training pixels, so that pixel
//! i of tile t is drawn with probability
//!
//!   p_i = (1 − share) / N + share · e_t / Σ_s e_s n_s.
//!
//! [`ErrorMap::draw`] returns with each pixel the importance weight 1 / (N · p_i), whose mean
//! under p is 1: a loss weighted by it has the uniform draw's expectation (unbiased), and
//! unweighted it leans on the pixels with the larger errors.

use super::rng::Rng;

/// The error map's settings (`trainer::TrainConfig::error_map`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorMapConfig {
    /// Share of a step's rays drawn by the error map, in [0, 1]; 0 draws every ray uniformly.
    pub share: f32,
    /// Tile side, pixels.
    pub tile: u32,
    /// Weight of a new ray's error in its tile's moving average, in (0, 1].
    pub rate: f32,
    /// Weight each ray's loss by its importance weight (see the module docs).
    pub reweight: bool,
}

impl ErrorMapConfig {
    /// No error map: every ray uniform (what files written before it existed trained with).
    pub const OFF: ErrorMapConfig = ErrorMapConfig { share: 0.0, ..ErrorMapConfig::DEFAULT };

    /// Half the rays by the error map, 8-pixel tiles, unweighted (what `trainer` trains with).
    /// Measured on fixtures/nerf/suzanne (`cargo bench --bench nerf -- convergence` with a 20 s
    /// budget, held-out PSNR at its end, load 3–12 on the 2 cores): uniform 28.90–29.54 dB
    /// (median of 6 runs 29.10); share 0.5 with 8-pixel tiles 29.82–30.17 (median of 3, 30.10),
    /// 16-pixel 28.67 and 29.72, 4-pixel 29.45–29.84 (median of 3, 29.60), 2-pixel 29.50; with
    /// 4-pixel tiles share 0.25 29.43, 0.75 28.86, and importance-weighted 28.20 (one run each).
    /// The same bench later, otherwise idle, three runs of this default: 28.44, 29.23, 29.72 (the
    /// step counts at 20 s varied from 753 to 882); side by side through `train` and `eval`
    /// (seeds 1–3, alternating) uniform 27.76 / 26.56 / 27.28 against 28.57 / 28.12 / 28.69.
    /// See README "Radiance fields".
    pub const DEFAULT: ErrorMapConfig = ErrorMapConfig { share: 0.5, tile: 8, rate: 0.3, reweight: false };
}

/// The tiles of one view.
#[derive(Clone, Debug)]
struct ViewTiles {
    width: usize,
    height: usize,
    across: usize,
    first_tile: usize,
    first_pixel: usize,
}

/// Per-tile running errors over all training views and the cumulative weights a draw bisects.
#[derive(Clone, Debug)]
pub struct ErrorMap {
    tile: usize,
    views: Vec<ViewTiles>,
    /// Per tile: the running squared error; negative while no ray has reached it.
    pub error: Vec<f32>,
    /// Per tile: its pixel count.
    pixels: Vec<u32>,
    /// Per tile: the cumulative draw weight Σ_{s ≤ t} e_s n_s ([`ErrorMap::refresh`]).
    cdf: Vec<f64>,
    total_pixels: usize,
}

impl ErrorMap {
    /// A map over views of the given (width, height), in the order of the training pixels
    /// (view by view, row by row), with `tile`-pixel tiles, every tile not yet reached.
    pub fn new(sizes: impl Iterator<Item = (usize, usize)>, tile: u32) -> ErrorMap {
        let tile = tile.max(1) as usize;
        let (mut views, mut pixels) = (Vec::new(), Vec::new());
        let mut first_pixel = 0;
        for (width, height) in sizes {
            let (across, down) = (width.div_ceil(tile), height.div_ceil(tile));
            views.push(ViewTiles { width, height, across, first_tile: pixels.len(), first_pixel });
            for ty in 0..down {
                for tx in 0..across {
                    let w = tile.min(width - tx * tile);
                    let h = tile.min(height - ty * tile);
                    pixels.push((w * h) as u32);
                }
            }
            first_pixel += width * height;
        }
        let n = pixels.len();
        let mut map =
            ErrorMap { tile, views, error: vec![-1.0; n], pixels, cdf: vec![0.0; n], total_pixels: first_pixel };
        map.refresh();
        map
    }

    /// Tiles of the map.
    pub fn n_tiles(&self) -> usize {
        self.error.len()
    }

    /// Training pixels the map covers.
    pub fn n_pixels(&self) -> usize {
        self.total_pixels
    }

    /// The tile of training pixel `pixel` (an index over all views' pixels).
    pub fn tile_of(&self, pixel: usize) -> usize {
        let v = &self.views[self.views.partition_point(|v| v.first_pixel <= pixel) - 1];
        let local = pixel - v.first_pixel;
        let (row, col) = (local / v.width, local % v.width);
        v.first_tile + (row / self.tile) * v.across + col / self.tile
    }

    /// Rebuilds the cumulative weights from the current errors (after [`ErrorMap::update`]s,
    /// before the next step's draws).
    pub fn refresh(&mut self) {
        let (mut sum, mut count) = (0.0f64, 0usize);
        for &e in self.error.iter().filter(|&&e| e >= 0.0) {
            sum += e as f64;
            count += 1;
        }
        let unseen = if count > 0 { sum / count as f64 } else { 1.0 };
        let mut acc = 0.0;
        for ((c, &e), &n) in self.cdf.iter_mut().zip(&self.error).zip(&self.pixels) {
            acc += if e >= 0.0 { e as f64 } else { unseen } * n as f64;
            *c = acc;
        }
    }

    /// Draws one training pixel with the probability of the module docs: returns the pixel
    /// (an index over all views' pixels), its tile and its importance weight 1 / (N · p_i).
    pub fn draw(&self, rng: &mut Rng, share: f32) -> (usize, usize, f32) {
        let total = self.cdf.last().copied().unwrap_or(0.0);
        let by_error = share > 0.0 && total > 0.0 && rng.uniform() < share;
        let (pixel, tile) = if by_error {
            let u = rng.uniform() as f64 * total;
            let t = self.cdf.partition_point(|&c| c <= u).min(self.n_tiles() - 1);
            let v = &self.views[self.views.partition_point(|v| v.first_tile <= t) - 1];
            let local = t - v.first_tile;
            let (y0, x0) = ((local / v.across) * self.tile, (local % v.across) * self.tile);
            let row = y0 + rng.below(self.tile.min(v.height - y0) as u64) as usize;
            let col = x0 + rng.below(self.tile.min(v.width - x0) as u64) as usize;
            (v.first_pixel + row * v.width + col, t)
        } else {
            let pixel = rng.below(self.total_pixels as u64) as usize;
            (pixel, self.tile_of(pixel))
        };
        // N · p_i = (1 − share) + share · N · w_t / (n_t · Σ w), w_t the tile's draw weight.
        let w_t = self.cdf[tile] - if tile > 0 { self.cdf[tile - 1] } else { 0.0 };
        let share = if total > 0.0 { share as f64 } else { 0.0 };
        let np = (1.0 - share) + share * self.total_pixels as f64 * w_t / (self.pixels[tile] as f64 * total);
        (pixel, tile, (1.0 / np) as f32)
    }

    /// Takes the per-tile errors a checkpoint kept (`None`: a fresh map) and rebuilds the draw
    /// weights; errors of another tile count are refused.
    pub fn restore(&mut self, errors: Option<Vec<f32>>) -> anyhow::Result<()> {
        let Some(errors) = errors else { return Ok(()) };
        anyhow::ensure!(
            errors.len() == self.n_tiles(),
            "its error map has {} tiles, the training views {}",
            errors.len(),
            self.n_tiles()
        );
        self.error = errors;
        self.refresh();
        Ok(())
    }

    /// Folds the squared error of one ray drawn in `tile` into the tile's moving average (the
    /// first ray to reach a tile sets it).
    pub fn update(&mut self, tile: usize, squared_error: f32, rate: f32) {
        let e = &mut self.error[tile];
        *e = if *e < 0.0 { squared_error } else { (1.0 - rate) * *e + rate * squared_error };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two views, 5×3 and 2×2 pixels, 2-pixel tiles: 3 × 2 tiles (sizes 4 4 2 / 2 2 1) and one
    /// tile of 4.
    fn map() -> ErrorMap {
        ErrorMap::new([(5, 3), (2, 2)].into_iter(), 2)
    }

    #[test]
    fn tiles_cover_every_pixel_once() {
        let m = map();
        assert_eq!(m.pixels, [4, 4, 2, 2, 2, 1, 4]);
        let mut count = vec![0u32; m.n_tiles()];
        for p in 0..19 {
            count[m.tile_of(p)] += 1;
        }
        assert_eq!(count, m.pixels);
        // Pixel 14 is (row 2, col 4) of view 0: tile (1, 2) = 5; pixel 15 is view 1's first.
        assert_eq!((m.tile_of(14), m.tile_of(15)), (5, 6));
    }

    #[test]
    fn draws_follow_the_stated_probabilities_and_weights_average_one() {
        // Errors 1, 0, 3, 0, 0, 2 and tile 6 never reached (counts at the mean 1): draw weights
        // e_t n_t = 4, 0, 6, 0, 0, 2, 4 (Σ 16). With share 0.5, a pixel of tile 0 has
        // N p = 0.5 + 0.5 · 19 · 4 / (4 · 16) = 1.09375; of tile 1, 0.5.
        let mut m = map();
        for (t, e) in [1.0, 0.0, 3.0, 0.0, 0.0, 2.0].into_iter().enumerate() {
            m.update(t, e, 0.3);
        }
        m.refresh();
        let mut rng = Rng::new(9);
        let n = 200_000;
        let mut hits = [0usize; 19];
        let mut weight_sum = 0.0f64;
        for _ in 0..n {
            let (p, t, w) = m.draw(&mut rng, 0.5);
            assert_eq!(m.tile_of(p), t);
            hits[p] += 1;
            weight_sum += w as f64;
        }
        // Pixel 0 (tile 0): p = 1.09375 / 19; 200,000 draws give 11,513 ± 105 (1σ).
        let want = n as f64 * 1.09375 / 19.0;
        assert!((hits[0] as f64 - want).abs() < 5.0 * want.sqrt(), "{} vs {want}", hits[0]);
        // Pixel 2 (tile 1, error 0): only the uniform half reaches it, p = 0.5 / 19.
        let want = n as f64 * 0.5 / 19.0;
        assert!((hits[2] as f64 - want).abs() < 5.0 * want.sqrt(), "{} vs {want}", hits[2]);
        // The importance weights average 1: E[w²] = Σ_i 1/(N² p_i) = 1.29, so their standard
        // deviation is 0.54 and 5σ of the mean of 200,000 is 0.006.
        assert!((weight_sum / n as f64 - 1.0).abs() < 0.006, "{}", weight_sum / n as f64);
        let (_, t, w) = m.draw(&mut Rng::new(1), 0.0);
        assert_eq!(w, 1.0, "tile {t}: a uniform draw has weight 1");
    }

    #[test]
    fn the_first_ray_sets_a_tile_and_later_ones_average() {
        let mut m = map();
        m.update(2, 0.5, 0.25);
        assert_eq!(m.error[2], 0.5);
        m.update(2, 1.5, 0.25);
        assert_eq!(m.error[2], 0.75);
    }

    #[test]
    fn restored_errors_set_the_draw_weights_and_a_wrong_tile_count_is_refused() {
        let mut m = map();
        let fresh = m.cdf.clone();
        m.restore(None).unwrap();
        assert_eq!(m.cdf, fresh);
        let n = m.n_tiles();
        let err = m.restore(Some(vec![1.0; n + 1])).unwrap_err().to_string();
        assert!(err.contains(&format!("{} tiles", n + 1)) && err.contains(&n.to_string()), "{err}");
        // All weight on tile 0: its cumulative weight is the total.
        let mut errors = vec![0.0; n];
        errors[0] = 2.0;
        m.restore(Some(errors.clone())).unwrap();
        assert_eq!(m.error, errors);
        assert_eq!(m.cdf[0], *m.cdf.last().unwrap());
        assert!(m.cdf[0] > 0.0);
    }
}
