//! The pool of roads that envs draw from on reset.

use std::sync::Arc;

use rand::{Rng, RngExt};
use rand_pcg::Pcg64Mcg;

use super::error::RoadError;
use super::spec::RoadSpec;
use super::table::Road;
use crate::limits::{MAX_POOL_SIZE, MAX_TABLE_SAMPLES};

fn default_count() -> usize {
    1
}

/// How to build a [`RoadPool`]: K roads from one spec. TOML: `count = 16` and a `[road]`
/// table holding a [`RoadSpec`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadPoolSpec {
    /// Number of roads K (≥ 1). For a fixed (non-generated) road all K share one table.
    #[serde(default = "default_count")]
    pub count: usize,
    /// The road spec each road is built from.
    pub road: RoadSpec,
    /// With `Some(κ_min)` (1/m, > 0, at most the spec's `max_curvature_1pm`), generated
    /// road k of K gets the curvature bound κ_min·(κ_max/κ_min)^(k/(K−1)) and its
    /// curvature-rate bound in proportion (so bends are entered over the same lengths),
    /// κ_max being the spec's: a pool from gentle to tight roads. None (default): every
    /// road has the spec's bounds. Ignored for fixed roads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_max_curvature_1pm: Option<f64>,
}

impl RoadPoolSpec {
    /// The spec of road `k`: the shared one, or with its curvature bounds spread
    /// ([`RoadPoolSpec::min_max_curvature_1pm`]).
    fn road_spec(&self, k: usize) -> RoadSpec {
        let mut road = self.road.clone();
        if let (Some(k_min), RoadSpec::Generated { max_curvature_1pm, max_curvature_rate_1pm2, .. }) =
            (self.min_max_curvature_1pm, &mut road)
        {
            let k_max = *max_curvature_1pm;
            let frac = if self.count > 1 { k as f64 / (self.count - 1) as f64 } else { 1.0 };
            let bound = k_min * (k_max / k_min).powf(frac);
            *max_curvature_rate_1pm2 *= bound / k_max;
            *max_curvature_1pm = bound;
        }
        road
    }
}

/// K roads, shared read-only by all envs (`Arc<Road>`): an env keeps only the index of its
/// road and a [`super::RoadCursor`], so per-env memory does not grow with road length.
#[derive(Debug, Clone)]
pub struct RoadPool {
    roads: Vec<Arc<Road>>,
}

/// The random stream that generated road `k` of a pool seeded `seed` is drawn from (apart
/// from every env's stream).
pub fn road_stream(seed: u64, k: u64) -> Pcg64Mcg {
    crate::rng::task_stream(seed, k)
}

impl RoadPool {
    /// Builds the K roads of `spec`. Generated road k is drawn from [`road_stream`]`(seed, k)`
    /// so the pool is the same bits for the same seed, whatever order roads are used in; a
    /// fixed road is built once and shared.
    ///
    /// At most [`MAX_POOL_SIZE`] roads of at most [`MAX_TABLE_SAMPLES`] table samples in
    /// all (checked before any road is built).
    pub fn build(spec: &RoadPoolSpec, seed: u64) -> Result<Self, RoadError> {
        if spec.count == 0 {
            return Err(RoadError::not_positive("count", 0.0));
        }
        if spec.count > MAX_POOL_SIZE {
            return Err(RoadError::out_of_range(
                "count",
                spec.count as f64,
                format!("a pool holds at most {MAX_POOL_SIZE} roads"),
            ));
        }
        if let Some(per_road) = spec.road.samples_per_road() {
            let total = per_road * spec.count as f64;
            if total > MAX_TABLE_SAMPLES as f64 {
                return Err(RoadError::out_of_range(
                    "count",
                    spec.count as f64,
                    format!(
                        "{} roads × {per_road} table samples = {total}; a pool's roads hold at most \
                         {MAX_TABLE_SAMPLES} samples in all",
                        spec.count
                    ),
                ));
            }
        }
        let roads = if spec.road.is_random() {
            (0..spec.count)
                .map(|k| spec.road_spec(k).build(&mut road_stream(seed, k as u64)).map(Arc::new))
                .collect::<Result<Vec<_>, _>>()?
        } else {
            let road = Arc::new(spec.road.build(&mut road_stream(seed, 0))?);
            vec![road; spec.count]
        };
        Ok(Self { roads })
    }

    /// A pool of given roads (at least one).
    pub fn from_roads(roads: Vec<Arc<Road>>) -> Result<Self, RoadError> {
        if roads.is_empty() {
            return Err(RoadError::not_positive("count", 0.0));
        }
        Ok(Self { roads })
    }

    /// Road k, if k < len.
    pub fn get(&self, k: usize) -> Option<&Arc<Road>> {
        self.roads.get(k)
    }

    /// Number of roads K (≥ 1).
    pub fn len(&self) -> usize {
        self.roads.len()
    }

    /// Always false: a pool holds at least one road.
    pub fn is_empty(&self) -> bool {
        self.roads.is_empty()
    }

    /// All roads, in index order.
    pub fn roads(&self) -> &[Arc<Road>] {
        &self.roads
    }

    /// Draws a road index uniformly (for a reset), with the road.
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> (usize, &Arc<Road>) {
        let k = rng.random_range(0..self.roads.len());
        (k, &self.roads[k])
    }
}
