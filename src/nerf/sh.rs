//! The spherical-harmonics encoding of view directions (degree 4, 16 coefficients), the
//! real orthonormal basis used by tiny-cuda-nn's `SphericalHarmonics` encoding in Instant-NGP.
//!
//! Input: a unit direction (x, y, z) in world space. Output: Y_l^m for l = 0..3, m = −l..l, in
//! that order. No gradient flows into directions (they are data, not parameters).

/// Number of coefficients of the degree-4 encoding.
pub const SH_DIM: usize = 16;

/// The 16 real SH basis functions at the unit direction `d`.
#[inline(always)]
pub fn sh4(d: [f32; 3]) -> [f32; SH_DIM] {
    let [x, y, z] = d;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        0.282_094_79,
        -0.488_602_51 * y,
        0.488_602_51 * z,
        -0.488_602_51 * x,
        1.092_548_4 * x * y,
        -1.092_548_4 * y * z,
        0.946_174_7 * zz - 0.315_391_57,
        -1.092_548_4 * x * z,
        0.546_274_2 * (xx - yy),
        0.590_043_6 * y * (3.0 * xx - yy),
        2.890_611_4 * x * y * z,
        0.457_045_8 * y * (1.0 - 5.0 * zz),
        0.373_176_33 * z * (5.0 * zz - 3.0),
        0.457_045_8 * x * (1.0 - 5.0 * zz),
        1.445_305_7 * z * (xx - yy),
        0.590_043_6 * x * (xx - 3.0 * yy),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_is_orthonormal_on_the_sphere() {
        // ∫ Y_i Y_j dΩ = δ_ij, by a Fibonacci-lattice quadrature of 40 000 points (4π/n weights);
        // its error for degree ≤ 6 products is far below 1e-3.
        let n = 40_000;
        let mut gram = [[0f64; SH_DIM]; SH_DIM];
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for k in 0..n {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            let y = sh4([(r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32]);
            for i in 0..SH_DIM {
                for j in 0..SH_DIM {
                    gram[i][j] += y[i] as f64 * y[j] as f64 * 4.0 * std::f64::consts::PI / n as f64;
                }
            }
        }
        for i in 0..SH_DIM {
            for j in 0..SH_DIM {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((gram[i][j] - want).abs() < 1e-3, "<Y{i}, Y{j}> = {}", gram[i][j]);
            }
        }
    }
}
