//! Noise estimated from the residuals: Helmert's variance component estimation.
//!
//! A pair's residual covariance is S = Σₖ θₖ Tₖ, with one component θ per radar and
//! noise kind (range σ², azimuth σ²) and one for the reference data (a scale on their
//! stated σ²), and Tₖ = Σₘ aₘ aₘᵀ over the pair's plots that carry it (aₘ: ∂residual /
//! ∂that plot's noise). With W = S⁻¹ at any fixed θ, qₖ = Σ (Wr)ᵀ Tₖ (Wr) has expectation
//! Σⱼ Hₖⱼ θⱼ, Hₖⱼ = Σ tr(W Tₖ W Tⱼ): solving H θ = q is unbiased whatever the weights
//! (up to the few degrees of freedom the fitted biases take, negligible against thousands
//! of pairs), and cov(θ) = 2 H⁻¹ at the true θ for Gaussian noise. Components another
//! radar's geometry cannot tell apart show as a large uncertainty, never as a silent
//! split.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

use crate::domain::NoiseFigures;
use crate::network::Network;

/// One variance component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Component {
    /// A radar's range noise, m².
    Range(usize),
    /// A radar's azimuth noise, rad².
    Azimuth(usize),
    /// The reference data, as a factor on their stated σ².
    Reference,
}

impl Component {
    /// The θ the weights of a solve under `network` assumed.
    fn assumed(self, network: &Network) -> f64 {
        match self {
            Component::Range(r) => network.radars[r].range_sigma_m.powi(2),
            Component::Azimuth(r) => network.radars[r].azimuth_sigma_rad.powi(2),
            Component::Reference => 1.0,
        }
    }
}

/// Helmert's sums over a set of inlier pairs, and how many pairs carried each component.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VarianceSums {
    q: BTreeMap<Component, f64>,
    h: BTreeMap<(Component, Component), f64>,
    pairs: BTreeMap<Component, usize>,
}

/// The sums of one link, whose pairs all carry the same (at most four) components:
/// accumulated densely, merged once.
#[derive(Debug, Clone)]
pub struct LinkSums {
    components: Vec<Component>,
    q: [f64; 4],
    h: [[f64; 4]; 4],
    pairs: usize,
}

/// One plot noise term of a pair's residual: its component (an index into the link's
/// components) and ∂residual/∂noise scaled so that its variance is θ.
pub type Piece = (usize, Vector2<f64>);

impl LinkSums {
    pub fn new(components: Vec<Component>) -> Self {
        debug_assert!(components.len() <= 4);
        LinkSums {
            components,
            q: [0.0; 4],
            h: [[0.0; 4]; 4],
            pairs: 0,
        }
    }

    /// Adds one pair: residual `r`, weight `w` = S⁻¹, its noise `pieces`.
    pub fn add(&mut self, r: &Vector2<f64>, w: &Matrix2<f64>, pieces: &[Piece]) {
        let wr = w * r;
        for (km, am) in pieces {
            self.q[*km] += am.dot(&wr).powi(2);
            let wam = w * am;
            for (kn, an) in pieces {
                self.h[*km][*kn] += an.dot(&wam).powi(2);
            }
        }
        self.pairs += 1;
    }
}

impl VarianceSums {
    pub fn merge_link(&mut self, link: &LinkSums) {
        if link.pairs == 0 {
            return;
        }
        for (i, &ci) in link.components.iter().enumerate() {
            *self.q.entry(ci).or_default() += link.q[i];
            *self.pairs.entry(ci).or_default() += link.pairs;
            for (j, &cj) in link.components.iter().enumerate() {
                *self.h.entry((ci, cj)).or_default() += link.h[i][j];
            }
        }
    }

    /// Each radar's estimated noise and its standard error, where both of its components
    /// rest on at least `min_pairs` pairs and come out positive; `weights` is the config
    /// whose sigmas weighted the pairs.
    pub fn estimate(&self, weights: &Network, min_pairs: usize) -> Vec<Option<NoiseEstimate>> {
        let n = weights.radars.len();
        let comps: Vec<Component> = self
            .q
            .keys()
            .copied()
            .filter(|c| {
                self.pairs.get(c).copied().unwrap_or(0) >= min_pairs
                    && self.h.get(&(*c, *c)).is_some_and(|h| *h > 0.0)
            })
            .collect();
        let mut out = vec![None; n];
        let k = comps.len();
        if k == 0 {
            return out;
        }
        let h = DMatrix::from_fn(k, k, |i, j| {
            self.h.get(&(comps[i], comps[j])).copied().unwrap_or(0.0)
        });
        let q = DVector::from_iterator(k, comps.iter().map(|c| self.q[c]));
        let Some(theta) = h.clone().cholesky().map(|c| c.solve(&q)) else {
            return out;
        };
        // cov(θ) = 2 H⁻¹ with H at the estimated θ: to first order, H scales with the
        // ratio of the assumed to the estimated variances.
        let scaled = DMatrix::from_fn(k, k, |i, j| {
            let ratio = |c: usize| comps[c].assumed(weights) / theta[c];
            h[(i, j)] * ratio(i) * ratio(j)
        });
        let Some(cov) = scaled.try_inverse().map(|m| m * 2.0) else {
            return out;
        };
        let sigma_of = |c: Component| -> Option<(f64, f64)> {
            let i = comps.iter().position(|x| *x == c)?;
            let var = cov[(i, i)];
            (theta[i] > 0.0 && var.is_finite() && var >= 0.0).then(|| {
                let s = theta[i].sqrt();
                // δσ = δθ / (2σ).
                (s, var.sqrt() / (2.0 * s))
            })
        };
        for (r, slot) in out.iter_mut().enumerate() {
            if let (Some((rs, rss)), Some((az, azs))) = (
                sigma_of(Component::Range(r)),
                sigma_of(Component::Azimuth(r)),
            ) {
                *slot = Some(NoiseEstimate {
                    noise: NoiseFigures {
                        range_sigma_m: rs,
                        azimuth_sigma_deg: az.to_degrees(),
                    },
                    sigma: NoiseFigures {
                        range_sigma_m: rss,
                        azimuth_sigma_deg: azs.to_degrees(),
                    },
                });
            }
        }
        out
    }
}

/// One radar's estimated noise and the standard error of each figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseEstimate {
    pub noise: NoiseFigures,
    pub sigma: NoiseFigures,
}
