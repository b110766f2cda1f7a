//! Gauss–Legendre quadrature: the turn geometry and the wheel distances are integrals of smooth
//! functions, and a 16-point rule integrates them to machine precision over a few subintervals,
//! so positions agree with the analytic velocities the IMU is synthesised from.

/// Nodes (on [-1, 1]) and weights of an n-point Gauss–Legendre rule.
#[derive(Clone, Debug)]
pub struct GaussLegendre {
    nodes: Vec<f64>,
    weights: Vec<f64>,
}

impl GaussLegendre {
    /// Computes the rule by Newton iteration on the Legendre polynomial P_n (Numerical Recipes
    /// `gauleg`): converges to ~1e-15 in a handful of steps from the Chebyshev guess.
    pub fn new(n: usize) -> Self {
        let n = n.max(1);
        let mut nodes = vec![0.0; n];
        let mut weights = vec![0.0; n];
        let m = n.div_ceil(2);
        for i in 0..m {
            let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                // Recurrence for P_n(x) and P_{n-1}(x).
                let (mut p0, mut p1) = (1.0, 0.0);
                for k in 0..n {
                    let p2 = p1;
                    p1 = p0;
                    p0 = ((2 * k + 1) as f64 * x * p1 - k as f64 * p2) / (k + 1) as f64;
                }
                dp = n as f64 * (x * p0 - p1) / (x * x - 1.0);
                let dx = p0 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            nodes[i] = -x;
            nodes[n - 1 - i] = x;
            let w = 2.0 / ((1.0 - x * x) * dp * dp);
            weights[i] = w;
            weights[n - 1 - i] = w;
        }
        Self { nodes, weights }
    }

    /// ∫_a^b f over `pieces` equal subintervals.
    #[inline]
    pub fn integrate<T, F>(&self, a: f64, b: f64, pieces: usize, mut f: F) -> T
    where
        T: std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T> + Default,
        F: FnMut(f64) -> T,
    {
        let pieces = pieces.max(1);
        let h = (b - a) / pieces as f64;
        let mut sum = T::default();
        for p in 0..pieces {
            let lo = a + h * p as f64;
            let half = 0.5 * h;
            let mid = lo + half;
            for (x, w) in self.nodes.iter().zip(&self.weights) {
                sum = sum + f(mid + half * x) * (w * half);
            }
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_polynomials_and_trig_exactly() {
        let gl = GaussLegendre::new(16);
        let weight_sum: f64 = gl.weights.iter().sum();
        assert!((weight_sum - 2.0).abs() < 1e-14);
        // Degree 31 is the rule's exactness limit: x^30 on [0, 1] = 1/31.
        let v: f64 = gl.integrate(0.0, 1.0, 1, |x| x.powi(30));
        assert!((v - 1.0 / 31.0).abs() < 1e-14, "{v}");
        let c: f64 = gl.integrate(0.0, 3.0, 2, f64::cos);
        assert!((c - 3.0f64.sin()).abs() < 1e-14, "{c}");
    }
}
