//! A Levenberg–Marquardt solver for calibration-shaped least squares: a block of parameters
//! shared by every view (intrinsics, the camera–projector transform) plus a small block per
//! view (a board pose). The Jacobian is taken by central differences block by block, so a
//! view's pose columns cost one evaluation of that view only; the normal equations are
//! dense (a few hundred unknowns at most) and solved by Cholesky with Marquardt's diagonal
//! damping. The final `JᵀJ` is returned for parameter uncertainties.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

/// A least-squares problem split into shared and per-view parameters.
pub(crate) trait BlockModel: Sync {
    /// Number of shared parameters (at the start of the parameter vector).
    fn shared_len(&self) -> usize;
    /// Number of views.
    fn view_count(&self) -> usize;
    /// Parameters per view (after the shared block, view by view).
    fn view_len(&self) -> usize;
    /// Residuals of one view.
    fn residual_len(&self, view: usize) -> usize;
    /// Writes the residuals of `view` into `out` (length [`BlockModel::residual_len`]).
    fn residuals(&self, shared: &[f64], view_params: &[f64], view: usize, out: &mut [f64]);
}

/// Outcome of a solve.
#[derive(Debug, Clone)]
pub(crate) struct LmSolution {
    /// Parameters at the minimum.
    pub params: Vec<f64>,
    /// Residuals at the minimum, view after view.
    pub residuals: Vec<f64>,
    /// `JᵀJ` at the minimum.
    pub jtj: DMatrix<f64>,
    /// Iterations used.
    pub iterations: usize,
}

fn offsets<M: BlockModel>(m: &M) -> Vec<usize> {
    let mut o = Vec::with_capacity(m.view_count() + 1);
    let mut acc = 0;
    for v in 0..m.view_count() {
        o.push(acc);
        acc += m.residual_len(v);
    }
    o.push(acc);
    o
}

fn view_params<'a, M: BlockModel>(m: &M, p: &'a [f64], v: usize) -> &'a [f64] {
    let s = m.shared_len() + v * m.view_len();
    &p[s..s + m.view_len()]
}

fn all_residuals<M: BlockModel>(m: &M, p: &[f64], off: &[usize]) -> Vec<f64> {
    let shared = &p[..m.shared_len()];
    let per_view: Vec<Vec<f64>> = (0..m.view_count())
        .into_par_iter()
        .map(|v| {
            let mut out = vec![0.0; off[v + 1] - off[v]];
            m.residuals(shared, view_params(m, p, v), v, &mut out);
            out
        })
        .collect();
    per_view.concat()
}

fn step_for(x: f64) -> f64 {
    1e-6 * x.abs().max(1e-2)
}

fn jacobian<M: BlockModel>(m: &M, p: &[f64], off: &[usize]) -> DMatrix<f64> {
    let n = p.len();
    let rows = off[m.view_count()];
    let ns = m.shared_len();
    let nv = m.view_len();
    // Shared columns: every view depends on them.
    let shared_cols: Vec<Vec<f64>> = (0..ns)
        .into_par_iter()
        .map(|j| {
            let h = step_for(p[j]);
            let mut plus = p.to_vec();
            plus[j] += h;
            let mut minus = p.to_vec();
            minus[j] -= h;
            let rp = all_residuals_seq(m, &plus, off);
            let rm = all_residuals_seq(m, &minus, off);
            rp.iter()
                .zip(&rm)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect()
        })
        .collect();
    // View columns: only that view's rows are non-zero.
    let view_blocks: Vec<Vec<Vec<f64>>> = (0..m.view_count())
        .into_par_iter()
        .map(|v| {
            let shared = &p[..ns];
            let base = view_params(m, p, v).to_vec();
            let len = off[v + 1] - off[v];
            (0..nv)
                .map(|k| {
                    let h = step_for(base[k]);
                    let mut plus = base.clone();
                    plus[k] += h;
                    let mut minus = base.clone();
                    minus[k] -= h;
                    let mut rp = vec![0.0; len];
                    let mut rm = vec![0.0; len];
                    m.residuals(shared, &plus, v, &mut rp);
                    m.residuals(shared, &minus, v, &mut rm);
                    rp.iter()
                        .zip(&rm)
                        .map(|(a, b)| (a - b) / (2.0 * h))
                        .collect()
                })
                .collect()
        })
        .collect();
    let mut j = DMatrix::<f64>::zeros(rows, n);
    for (c, col) in shared_cols.iter().enumerate() {
        for (r, &val) in col.iter().enumerate() {
            j[(r, c)] = val;
        }
    }
    for (v, block) in view_blocks.iter().enumerate() {
        for (k, col) in block.iter().enumerate() {
            let c = ns + v * nv + k;
            for (r, &val) in col.iter().enumerate() {
                j[(off[v] + r, c)] = val;
            }
        }
    }
    j
}

fn all_residuals_seq<M: BlockModel>(m: &M, p: &[f64], off: &[usize]) -> Vec<f64> {
    let shared = &p[..m.shared_len()];
    let mut out = vec![0.0; off[m.view_count()]];
    for v in 0..m.view_count() {
        m.residuals(
            shared,
            view_params(m, p, v),
            v,
            &mut out[off[v]..off[v + 1]],
        );
    }
    out
}

fn cost(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Minimises the sum of squared residuals from `init`.
pub(crate) fn solve<M: BlockModel>(m: &M, init: Vec<f64>, max_iterations: usize) -> LmSolution {
    let off = offsets(m);
    let mut p = init;
    let mut r = all_residuals(m, &p, &off);
    let mut c = cost(&r);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut jm = jacobian(m, &p, &off);
    while iterations < max_iterations {
        iterations += 1;
        let jt = jm.transpose();
        let a = &jt * &jm;
        let g = &jt * DVector::from_column_slice(&r);
        let max_diag = a.diagonal().iter().fold(0.0f64, |acc, v| acc.max(*v));
        let mut improved = false;
        let mut small_step = false;
        while lambda < 1e16 {
            let mut damped = a.clone();
            for i in 0..damped.nrows() {
                let d = damped[(i, i)].max(1e-12 * max_diag).max(1e-30);
                damped[(i, i)] += lambda * d;
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = -chol.solve(&g);
            let pnew: Vec<f64> = p.iter().zip(delta.iter()).map(|(a, b)| a + b).collect();
            let rnew = all_residuals(m, &pnew, &off);
            let cnew = cost(&rnew);
            if cnew.is_finite() && cnew < c {
                let rel = (c - cnew) / c.max(1e-300);
                let step_norm = delta.norm();
                let p_norm = p.iter().map(|x| x * x).sum::<f64>().sqrt();
                small_step = rel < 1e-12 || step_norm < 1e-12 * (p_norm + 1e-12);
                p = pnew;
                r = rnew;
                c = cnew;
                lambda = (lambda * 0.1).max(1e-12);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        jm = jacobian(m, &p, &off);
        if small_step {
            break;
        }
    }
    let jtj = jm.transpose() * &jm;
    LmSolution {
        params: p,
        residuals: r,
        jtj,
        iterations,
    }
}

/// Standard deviations of the first `count` parameters from `σ² (JᵀJ)⁻¹`, with σ² the
/// residual variance (sum of squares over degrees of freedom). `None` entries where JᵀJ is
/// singular.
pub(crate) fn standard_deviations(sol: &LmSolution, count: usize) -> Vec<Option<f64>> {
    let m = sol.residuals.len();
    let n = sol.params.len();
    if m <= n {
        return vec![None; count];
    }
    let sigma2 = cost(&sol.residuals) / (m - n) as f64;
    // Scale to unit diagonal for a well-conditioned inverse.
    let d: Vec<f64> = (0..n).map(|i| sol.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let scaled = DMatrix::from_fn(n, n, |i, j| sol.jtj[(i, j)] / (d[i] * d[j]));
    let Some(inv) = scaled.cholesky().map(|c| c.inverse()) else {
        return vec![None; count];
    };
    (0..count)
        .map(|i| {
            let v = inv[(i, i)] / (d[i] * d[i]) * sigma2;
            (v.is_finite() && v >= 0.0).then(|| v.sqrt())
        })
        .collect()
}

/// Reciprocal condition number of `JᵀJ` after scaling to unit diagonal (≈ 0 means some
/// parameter combination is not determined by the data, e.g. parallel board poses).
pub(crate) fn reciprocal_condition(sol: &LmSolution) -> f64 {
    let n = sol.params.len();
    let d: Vec<f64> = (0..n).map(|i| sol.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let scaled = DMatrix::from_fn(n, n, |i, j| sol.jtj[(i, j)] / (d[i] * d[j]));
    let eig = nalgebra::SymmetricEigen::new(scaled);
    let max = eig.eigenvalues.iter().fold(0.0f64, |a, v| a.max(*v));
    let min = eig.eigenvalues.iter().fold(f64::MAX, |a, v| a.min(*v));
    if max > 0.0 { (min / max).max(0.0) } else { 0.0 }
}
