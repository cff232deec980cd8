//! Weighted linear least squares for the handful of unknowns the lighting fits have
//! (normal equations in f64, solved by Gaussian elimination with partial pivoting; a few
//! dozen columns at most, so no factorisation library is worth its dependency).

/// Accumulates AᵀWA and AᵀWy row by row.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    n: usize,
    ata: Vec<f64>,
    aty: Vec<f64>,
    /// Σ w y and Σ w y², for R².
    sy: f64,
    syy: f64,
    sw: f64,
    rows: usize,
}

/// A solved fit.
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    /// Coefficients, one per column.
    pub beta: Vec<f64>,
    /// Share of the weighted variance of y the fit explains, in [0, 1].
    pub r2: f64,
}

impl NormalEquations {
    /// Empty equations for `n` unknowns.
    pub fn new(n: usize) -> Self {
        NormalEquations { n, ata: vec![0.0; n * n], aty: vec![0.0; n], sy: 0.0, syy: 0.0, sw: 0.0, rows: 0 }
    }

    /// Adds the row `x` (length n) with target `y` and weight `w`.
    pub fn add(&mut self, x: &[f64], y: f64, w: f64) {
        debug_assert_eq!(x.len(), self.n);
        for i in 0..self.n {
            let wxi = w * x[i];
            self.aty[i] += wxi * y;
            for j in i..self.n {
                self.ata[i * self.n + j] += wxi * x[j];
            }
        }
        self.sy += w * y;
        self.syy += w * y * y;
        self.sw += w;
        self.rows += 1;
    }

    /// Rows added.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Solves with a small ridge (`ridge` times the mean diagonal) that keeps columns which
    /// the data cannot tell apart (a flat mesh has one normal) solvable. None without data.
    pub fn solve(&self, ridge: f64) -> Option<Fit> {
        let n = self.n;
        if self.rows < n || self.sw <= 0.0 {
            return None;
        }
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = if j >= i { self.ata[i * n + j] } else { self.ata[j * n + i] };
            }
        }
        let mean_diag = (0..n).map(|i| a[i * n + i]).sum::<f64>() / n as f64;
        for i in 0..n {
            a[i * n + i] += ridge * mean_diag.max(1e-300);
        }
        let beta = solve(a, self.aty.clone(), n)?;
        // Residual sum of squares from the accumulated moments: Σw(y − xβ)² = Σwy² − 2βᵀAᵀWy + βᵀAᵀWAβ.
        let mut quad = 0.0;
        for i in 0..n {
            for j in 0..n {
                let aij = if j >= i { self.ata[i * n + j] } else { self.ata[j * n + i] };
                quad += beta[i] * aij * beta[j];
            }
        }
        let cross: f64 = (0..n).map(|i| beta[i] * self.aty[i]).sum();
        let ss_res = (self.syy - 2.0 * cross + quad).max(0.0);
        let ss_tot = self.syy - self.sy * self.sy / self.sw;
        // A target with (next to) no variance has nothing to explain. Σwy² − (Σwy)²/Σw loses
        // about rows × ε of Σwy² to rounding, which over millions of texels of one colour is
        // 10⁻¹⁰ of it: that noise must not read as variance that a light "explains". 10⁻⁸
        // is a relative spread of 10⁻⁴, far below one 8-bit step (4·10⁻³).
        let r2 = if ss_tot <= 1e-8 * self.syy.max(1e-300) { 0.0 } else { (1.0 - ss_res / ss_tot).clamp(0.0, 1.0) };
        Some(Fit { beta, r2 })
    }
}

/// Gaussian elimination with partial pivoting on the row-major n×n `a`.
fn solve(mut a: Vec<f64>, mut b: Vec<f64>, n: usize) -> Option<Vec<f64>> {
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))?;
        if a[p * n + c].abs() < 1e-300 {
            return None;
        }
        if p != c {
            for k in 0..n {
                a.swap(c * n + k, p * n + k);
            }
            b.swap(c, p);
        }
        for r in c + 1..n {
            let f = a[r * n + c] / a[c * n + c];
            if f == 0.0 {
                continue;
            }
            for k in c..n {
                a[r * n + k] -= f * a[c * n + k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        x[r] = (b[r] - (r + 1..n).map(|k| a[r * n + k] * x[k]).sum::<f64>()) / a[r * n + r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exact_linear_law_is_recovered_with_r2_one_and_noise_explains_nothing() {
        let mut state = 7u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64 - 0.5
        };
        let mut exact = NormalEquations::new(4);
        let mut noise = NormalEquations::new(4);
        for _ in 0..500 {
            let x = [1.0, rnd(), rnd(), rnd()];
            exact.add(&x, 0.3 + 0.5 * x[2] - 0.2 * x[1] + 0.1 * x[3], 1.0 + x[1].abs());
            noise.add(&x, rnd(), 1.0);
        }
        let fit = exact.solve(0.0).expect("solvable");
        for (b, e) in fit.beta.iter().zip([0.3, -0.2, 0.5, 0.1]) {
            assert!((b - e).abs() < 1e-9, "{:?}", fit.beta);
        }
        assert!((fit.r2 - 1.0).abs() < 1e-9);
        assert!(noise.solve(0.0).expect("solvable").r2 < 0.05);
    }

    #[test]
    fn a_constant_target_over_millions_of_rows_is_explained_by_nothing() {
        // One colour over a 2048² texture, seen under normals that vary: rounding in the
        // moments must not become an R² (it was 0.99 on a flat-coloured quad).
        let mut e = NormalEquations::new(4);
        let y = srgb_like(0.6);
        for k in 0..(2048 * 2048) {
            let t = k as f64 * 1e-6;
            e.add(&[1.0, t.sin(), t.cos(), (0.5 * t).sin()], y, 1.0 + (k % 7) as f64 * 0.1);
        }
        assert_eq!(e.solve(1e-6).expect("solvable").r2, 0.0);
    }

    fn srgb_like(v: f64) -> f64 {
        ((v + 0.055) / 1.055).powf(2.4)
    }

    #[test]
    fn too_few_rows_or_no_weight_give_no_fit() {
        let mut e = NormalEquations::new(3);
        e.add(&[1.0, 2.0, 3.0], 1.0, 1.0);
        assert!(e.solve(0.0).is_none());
    }
}
