//! Local image features: keypoints with their descriptors, the [`FeatureExtractor`] trait that a
//! detector (SURF today, SIFT or ORB for comparison later) implements, and brute-force descriptor
//! matching with a ratio test and a cross-check, as MATLAB's `matchFeatures` does it.
//!
//! # Frames and conventions
//!
//! - **Pixels** (OpenCV's): `(0, 0)` is the centre of the top-left pixel, `x` to the right, `y`
//!   down. [`Keypoint::position_px`] is `[x, y]` with sub-pixel precision.
//! - **Angles**: [`Keypoint::orientation_rad`] is measured from image `+x` towards image `+y`
//!   (clockwise as the image is shown), in `(−π, π]`.
//! - **Descriptors** are `f32` vectors of one dimension per [`Features`] set, stored flat; matching
//!   compares them by Euclidean (L2) distance.
//!
//! All code here is pure: no IO, no clock, no threads; nothing panics on any input, and the same
//! inputs give the same output bit for bit.

pub mod surf;

use serde::{Deserialize, Serialize};

/// Default of [`MatchOptions::ratio`]: MATLAB's `matchFeatures` `MaxRatio` (on squared
/// distances).
pub const DEFAULT_MATCH_RATIO: f32 = 0.6;

/// Partial sums of one distance computation: a multiple of the SIMD width, so that the inner loop
/// vectorises.
const DISTANCE_LANES: usize = 8;

// `accumulate_lanes` and the lane sum of `squared_distances` are written out for eight lanes.
const _: () = assert!(DISTANCE_LANES == 8);

/// Queries compared at once against each train descriptor.
const QUERY_BLOCK: usize = 4;

/// Errors of building a [`Features`] set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FeaturesError {
    /// The flat descriptor buffer does not hold `dimension` values per keypoint.
    #[error(
        "{keypoints} keypoints of dimension {dimension} need {expected_len} descriptor values, got {actual_len}"
    )]
    DescriptorLengthMismatch {
        keypoints: usize,
        dimension: usize,
        expected_len: usize,
        actual_len: usize,
    },
    /// A descriptor value is NaN or infinite.
    #[error("descriptor {keypoint} has a non-finite value at component {component}")]
    NonFiniteDescriptor { keypoint: usize, component: usize },
    /// Descriptors of dimension zero cannot be matched.
    #[error("descriptor dimension must be at least 1")]
    ZeroDimension,
}

/// Errors of [`match_features`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum MatchError {
    /// The two sets have descriptors of different dimensions.
    #[error(
        "query descriptors have dimension {query_dimension}, train descriptors {train_dimension}"
    )]
    DimensionMismatch {
        query_dimension: usize,
        train_dimension: usize,
    },
    /// [`MatchOptions::ratio`] is not in `(0, 1]`.
    #[error("ratio {ratio} is not in (0, 1]")]
    InvalidRatio { ratio: f32 },
    /// [`MatchOptions::max_distance`] is negative or not finite.
    #[error("maximum distance {max_distance} is negative or not finite")]
    InvalidMaxDistance { max_distance: f32 },
}

/// One detected interest point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Position `[x, y]` in pixels, `(0, 0)` the centre of the top-left pixel.
    pub position_px: [f64; 2],
    /// Scale as the σ of the equivalent Gaussian, in pixels (SURF: `1.2 · filter_size / 9`).
    pub scale_px: f64,
    /// Dominant orientation, from image `+x` towards `+y`, in `(−π, π]`; 0 for upright features.
    pub orientation_rad: f64,
    /// Detector response (SURF: the determinant of the approximated Hessian); larger is stronger.
    pub response: f64,
    /// Sign of the Laplacian (trace of the Hessian): `true` for a dark blob on a bright
    /// background. Extractors without such a contrast sign set it to `true` for every keypoint,
    /// which makes [`MatchOptions::same_laplacian_sign_only`] a no-op.
    pub laplacian_positive: bool,
}

/// Keypoints and their descriptors, one descriptor of [`Features::dimension`] values per keypoint.
///
/// The descriptors are stored flat; the constructor checks that the buffer matches the keypoints
/// and holds only finite values, so accessors never fail for indices below [`Features::len`].
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    keypoints: Vec<Keypoint>,
    descriptors: Vec<f32>,
    dimension: usize,
}

impl Features {
    /// A set of keypoints with their descriptors, `descriptors[i·dimension..(i+1)·dimension]`
    /// belonging to `keypoints[i]`.
    ///
    /// # Errors
    ///
    /// [`FeaturesError::ZeroDimension`] if `dimension` is 0,
    /// [`FeaturesError::DescriptorLengthMismatch`] if `descriptors` does not hold exactly
    /// `dimension` values per keypoint, [`FeaturesError::NonFiniteDescriptor`] if a value is NaN or
    /// infinite.
    pub fn new(
        keypoints: Vec<Keypoint>,
        descriptors: Vec<f32>,
        dimension: usize,
    ) -> Result<Self, FeaturesError> {
        if dimension == 0 {
            return Err(FeaturesError::ZeroDimension);
        }
        let expected_len = keypoints.len().checked_mul(dimension);
        if expected_len != Some(descriptors.len()) {
            return Err(FeaturesError::DescriptorLengthMismatch {
                keypoints: keypoints.len(),
                dimension,
                expected_len: expected_len.unwrap_or(usize::MAX),
                actual_len: descriptors.len(),
            });
        }
        if let Some(flat) = descriptors.iter().position(|v| !v.is_finite()) {
            return Err(FeaturesError::NonFiniteDescriptor {
                keypoint: flat / dimension,
                component: flat % dimension,
            });
        }
        Ok(Self {
            keypoints,
            descriptors,
            dimension,
        })
    }

    /// An empty set whose (future) descriptors have `dimension` values; a dimension of 0 is
    /// taken as 1.
    #[must_use]
    pub fn empty(dimension: usize) -> Self {
        Self {
            keypoints: Vec::new(),
            descriptors: Vec::new(),
            dimension: dimension.max(1),
        }
    }

    /// Number of keypoints.
    #[must_use]
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether the set holds no keypoint.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Values per descriptor.
    #[must_use]
    pub fn dimension(&self) -> usize {
        self.dimension
    }

    /// All keypoints, in the extractor's order.
    #[must_use]
    pub fn keypoints(&self) -> &[Keypoint] {
        &self.keypoints
    }

    /// Keypoint `index`, `None` past the end.
    #[must_use]
    pub fn keypoint(&self, index: usize) -> Option<&Keypoint> {
        self.keypoints.get(index)
    }

    /// Descriptor of keypoint `index`, `None` past the end.
    #[must_use]
    pub fn descriptor(&self, index: usize) -> Option<&[f32]> {
        let start = index.checked_mul(self.dimension)?;
        self.descriptors
            .get(start..start.checked_add(self.dimension)?)
    }

    /// Keypoints with their descriptors, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = (&Keypoint, &[f32])> {
        self.keypoints
            .iter()
            .zip(self.descriptors.chunks_exact(self.dimension))
    }

    /// Keypoints and the flat descriptor buffer, taken apart (the inverse of [`Features::new`]).
    #[must_use]
    pub fn into_parts(self) -> (Vec<Keypoint>, Vec<f32>, usize) {
        (self.keypoints, self.descriptors, self.dimension)
    }
}

/// A detector and descriptor of local features in 8-bit grey images.
pub trait FeatureExtractor {
    /// Short name of the method, for logs and comparison tables (e.g. `"surf"`).
    fn name(&self) -> &'static str;

    /// Detects keypoints in `image` and describes them. Never fails: an image too small or too
    /// flat for any feature gives an empty set.
    fn extract(&self, image: &image::GrayImage) -> Features;
}

/// How [`match_features`] accepts a match.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatchOptions {
    /// Ratio test as MATLAB's `MaxRatio` with its default `SSD` metric: a query's nearest train
    /// descriptor is accepted only if its *squared* distance is at most `ratio` times the squared
    /// distance of the second nearest; in `(0, 1]`. Lowe's ratio `r` on plain distances is
    /// `ratio = r²` (MATLAB's default 0.6 is `r ≈ 0.775`). A query with a single candidate passes.
    pub ratio: f32,
    /// Keep a match only if the query is also the nearest of all queries to its train
    /// descriptor (mutual nearest neighbours; MATLAB's `Unique`, which defaults to false there).
    pub cross_check: bool,
    /// Reject matches whose L2 distance exceeds this; `None` for no limit.
    pub max_distance: Option<f32>,
    /// Compare only descriptors whose keypoints have the same [`Keypoint::laplacian_positive`]
    /// (SURF's contrast sign: a bright blob never matches a dark one). The ratio test and the
    /// cross-check then see only candidates of the same sign.
    pub same_laplacian_sign_only: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            ratio: DEFAULT_MATCH_RATIO,
            cross_check: true,
            max_distance: None,
            same_laplacian_sign_only: true,
        }
    }
}

/// An accepted correspondence between a query and a train keypoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Match {
    /// Index of the keypoint in the query set.
    pub query: usize,
    /// Index of the keypoint in the train set.
    pub train: usize,
    /// L2 distance between the two descriptors.
    pub distance: f32,
}

/// Brute-force nearest-neighbour matching of `query` descriptors against `train` descriptors by
/// L2 distance, with the ratio test, the optional cross-check and distance limit of `options`.
///
/// Each query yields at most one match; the result is sorted by query index. Ties in distance go
/// to the lower index. The cost is `O(n·m·dimension)`, halved by the Laplacian sign: two sets of
/// about 6 300 SURF features match in about 0.25 s on one core (release build).
///
/// # Errors
///
/// [`MatchError::DimensionMismatch`] if the sets' descriptor dimensions differ,
/// [`MatchError::InvalidRatio`] or [`MatchError::InvalidMaxDistance`] for options out of range.
pub fn match_features(
    query: &Features,
    train: &Features,
    options: MatchOptions,
) -> Result<Vec<Match>, MatchError> {
    if query.dimension != train.dimension {
        return Err(MatchError::DimensionMismatch {
            query_dimension: query.dimension,
            train_dimension: train.dimension,
        });
    }
    if !(options.ratio > 0.0 && options.ratio <= 1.0) {
        return Err(MatchError::InvalidRatio {
            ratio: options.ratio,
        });
    }
    if let Some(max_distance) = options.max_distance
        && !(max_distance.is_finite() && max_distance >= 0.0)
    {
        return Err(MatchError::InvalidMaxDistance { max_distance });
    }
    let mut matches = Vec::new();
    if options.same_laplacian_sign_only {
        for sign in [false, true] {
            let query_group = Group::of_sign(query, sign);
            let train_group = Group::of_sign(train, sign);
            match_group(&query_group, &train_group, options, &mut matches);
        }
    } else {
        match_group(
            &Group::all(query),
            &Group::all(train),
            options,
            &mut matches,
        );
    }
    matches.sort_by_key(|m| m.query);
    Ok(matches)
}

/// Lanes of [`DISTANCE_LANES`] descriptor components.
type Lanes = [f32; DISTANCE_LANES];

/// Descriptors compared with each other, each with its index in its set: a contiguous copy,
/// each descriptor zero-padded to whole [`Lanes`] (padding adds exactly 0 to a distance).
struct Group {
    indices: Vec<usize>,
    lanes: Vec<Lanes>,
    lanes_per_descriptor: usize,
}

impl Group {
    fn new<'a>(dimension: usize, members: impl Iterator<Item = (usize, &'a [f32])>) -> Self {
        let lanes_per_descriptor = dimension.div_ceil(DISTANCE_LANES);
        let mut indices = Vec::new();
        let mut lanes = Vec::new();
        for (index, descriptor) in members {
            indices.push(index);
            lanes.extend(padded_lanes(descriptor, lanes_per_descriptor));
        }
        Self {
            indices,
            lanes,
            lanes_per_descriptor,
        }
    }

    fn all(features: &Features) -> Self {
        Self::new(
            features.dimension,
            features.iter().enumerate().map(|(i, (_, d))| (i, d)),
        )
    }

    fn of_sign(features: &Features, laplacian_positive: bool) -> Self {
        Self::new(
            features.dimension,
            features
                .iter()
                .enumerate()
                .filter(move |(_, (k, _))| k.laplacian_positive == laplacian_positive)
                .map(|(i, (_, d))| (i, d)),
        )
    }

    fn rows(&self) -> std::slice::ChunksExact<'_, Lanes> {
        self.lanes.chunks_exact(self.lanes_per_descriptor.max(1))
    }
}

/// `descriptor` as `count` lanes, zero-padded.
fn padded_lanes(descriptor: &[f32], count: usize) -> impl Iterator<Item = Lanes> + '_ {
    (0..count).map(move |c| {
        let mut lane = [0.0; DISTANCE_LANES];
        let start = c * DISTANCE_LANES;
        let part = descriptor.get(start..).unwrap_or_default();
        for (l, v) in lane.iter_mut().zip(part) {
            *l = *v;
        }
        lane
    })
}

/// Nearest and second-nearest squared distances seen so far for one query.
#[derive(Clone, Copy)]
struct Nearest {
    best_squared: f32,
    second_squared: f32,
    best_index: usize,
}

impl Nearest {
    const NONE: Self = Self {
        best_squared: f32::INFINITY,
        second_squared: f32::INFINITY,
        best_index: usize::MAX,
    };

    fn offer(&mut self, squared: f32, index: usize) {
        if squared < self.best_squared {
            self.second_squared = self.best_squared;
            self.best_squared = squared;
            self.best_index = index;
        } else if squared < self.second_squared {
            self.second_squared = squared;
        }
    }
}

/// Matches within one group pair, appending to `matches` (in group order, unsorted).
///
/// Queries go in blocks of [`QUERY_BLOCK`] against each train descriptor, so that each train
/// descriptor is loaded once per block; queries and trains are visited in ascending order and
/// only a strictly smaller distance replaces a nearest, so ties go to the lower index.
fn match_group(query: &Group, train: &Group, options: MatchOptions, matches: &mut Vec<Match>) {
    if query.indices.is_empty() || train.indices.is_empty() {
        return;
    }
    let mut train_best_squared = vec![f32::INFINITY; train.indices.len()];
    let mut train_best_query = vec![usize::MAX; train.indices.len()];
    let mut nearest = vec![Nearest::NONE; query.indices.len()];
    let block_len = QUERY_BLOCK * query.lanes_per_descriptor.max(1);
    let mut blocks = query.lanes.chunks_exact(block_len);
    let mut first_query = 0;
    for block in blocks.by_ref() {
        let mut rows = block.chunks_exact(query.lanes_per_descriptor.max(1));
        let queries: [&[Lanes]; QUERY_BLOCK] =
            std::array::from_fn(|_| rows.next().unwrap_or_default());
        scan_trains(
            queries,
            first_query,
            train,
            &mut nearest,
            &mut train_best_squared,
            &mut train_best_query,
        );
        first_query += QUERY_BLOCK;
    }
    for q in blocks
        .remainder()
        .chunks_exact(query.lanes_per_descriptor.max(1))
    {
        scan_trains(
            [q],
            first_query,
            train,
            &mut nearest,
            &mut train_best_squared,
            &mut train_best_query,
        );
        first_query += 1;
    }
    let ratio = f64::from(options.ratio);
    for (qi, n) in nearest.iter().enumerate() {
        let (Some(&query_index), Some(&train_index)) =
            (query.indices.get(qi), train.indices.get(n.best_index))
        else {
            continue;
        };
        let unambiguous = n.second_squared.is_infinite()
            || f64::from(n.best_squared) <= ratio * f64::from(n.second_squared);
        if !unambiguous {
            continue;
        }
        if options.cross_check && train_best_query.get(n.best_index) != Some(&qi) {
            continue;
        }
        let distance = n.best_squared.sqrt();
        if options.max_distance.is_some_and(|max| distance > max) {
            continue;
        }
        matches.push(Match {
            query: query_index,
            train: train_index,
            distance,
        });
    }
}

/// Offers every train descriptor to the `N` queries numbered from `first_query`, and those
/// queries to every train descriptor's nearest.
fn scan_trains<const N: usize>(
    queries: [&[Lanes]; N],
    first_query: usize,
    train: &Group,
    nearest: &mut [Nearest],
    train_best_squared: &mut [f32],
    train_best_query: &mut [usize],
) {
    let Some(block_nearest) = nearest.get_mut(first_query..first_query + N) else {
        return;
    };
    let trains = train.indices.len();
    let (Some(train_best_squared), Some(train_best_query)) = (
        train_best_squared.get_mut(..trains),
        train_best_query.get_mut(..trains),
    ) else {
        return;
    };
    for (ti, t) in train.rows().enumerate() {
        let distances = squared_distances(&queries, t);
        for r in 0..N {
            let d = distances[r];
            block_nearest[r].offer(d, ti);
            if d < train_best_squared[ti] {
                train_best_squared[ti] = d;
                train_best_query[ti] = first_query + r;
            }
        }
    }
}

/// Squared L2 distances of `N` padded descriptors to `t`. Each is accumulated lane-wise and
/// the lanes summed in a fixed order, so that a descriptor's distance does not depend on `N` or
/// on its place in the block. Lanes of `t` beyond a query's are ignored.
fn squared_distances<const N: usize>(queries: &[&[Lanes]; N], t: &[Lanes]) -> [f32; N] {
    let mut lanes = [[0.0f32; DISTANCE_LANES]; N];
    for (c, tc) in t.iter().enumerate() {
        for r in 0..N {
            if let Some(qc) = queries[r].get(c) {
                accumulate_lanes(&mut lanes[r], qc, tc);
            }
        }
    }
    let mut out = [0.0f32; N];
    for r in 0..N {
        let l = &lanes[r];
        out[r] = ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]));
    }
    out
}

/// `acc[l] += (q[l] − t[l])²` for the eight lanes, written out: constant indices into arrays need
/// no bounds check even in unoptimised test builds, and vectorise in release builds.
#[inline(always)]
fn accumulate_lanes(
    acc: &mut [f32; DISTANCE_LANES],
    q: &[f32; DISTANCE_LANES],
    t: &[f32; DISTANCE_LANES],
) {
    let d = [
        q[0] - t[0],
        q[1] - t[1],
        q[2] - t[2],
        q[3] - t[3],
        q[4] - t[4],
        q[5] - t[5],
        q[6] - t[6],
        q[7] - t[7],
    ];
    acc[0] += d[0] * d[0];
    acc[1] += d[1] * d[1];
    acc[2] += d[2] * d[2];
    acc[3] += d[3] * d[3];
    acc[4] += d[4] * d[4];
    acc[5] += d[5] * d[5];
    acc[6] += d[6] * d[6];
    acc[7] += d[7] * d[7];
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn keypoint(x: f64, laplacian_positive: bool) -> Keypoint {
        Keypoint {
            position_px: [x, 0.0],
            scale_px: 2.0,
            orientation_rad: 0.0,
            response: 1.0,
            laplacian_positive,
        }
    }

    fn random_features(rng: &mut ChaCha8Rng, n: usize, dimension: usize) -> Features {
        let keypoints = (0..n)
            .map(|i| keypoint(i as f64, rng.random::<bool>()))
            .collect();
        let descriptors = (0..n * dimension).map(|_| rng.random::<f32>()).collect();
        Features::new(keypoints, descriptors, dimension).unwrap()
    }

    /// Reference: sorted candidates and a separate backward search, one pair at a time (the
    /// same distance kernel, so that sums round identically).
    fn reference_matches(a: &Features, b: &Features, options: MatchOptions) -> Vec<Match> {
        let dist = |i: usize, j: usize| {
            let (x, y) = (a.descriptor(i).unwrap(), b.descriptor(j).unwrap());
            let lanes =
                |d: &[f32]| padded_lanes(d, d.len().div_ceil(DISTANCE_LANES)).collect::<Vec<_>>();
            squared_distances(&[&lanes(x)[..]], &lanes(y))[0]
        };
        let same = |i: usize, j: usize| {
            !options.same_laplacian_sign_only
                || a.keypoints()[i].laplacian_positive == b.keypoints()[j].laplacian_positive
        };
        let mut out = Vec::new();
        for i in 0..a.len() {
            let mut cands: Vec<(f32, usize)> = (0..b.len())
                .filter(|&j| same(i, j))
                .map(|j| (dist(i, j), j))
                .collect();
            cands.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let Some(&(d1, j)) = cands.first() else {
                continue;
            };
            if let Some(&(d2, _)) = cands.get(1)
                && f64::from(d1) > f64::from(options.ratio) * f64::from(d2)
            {
                continue;
            }
            if options.cross_check {
                let back = (0..a.len())
                    .filter(|&k| same(k, j))
                    .min_by(|&k, &l| dist(k, j).total_cmp(&dist(l, j)).then(k.cmp(&l)));
                if back != Some(i) {
                    continue;
                }
            }
            out.push(Match {
                query: i,
                train: j,
                distance: d1.sqrt(),
            });
        }
        out
    }

    #[test]
    fn construction_checks_lengths_and_values() {
        let kps = vec![keypoint(0.0, true), keypoint(1.0, false)];
        assert_eq!(
            Features::new(kps.clone(), vec![0.0; 5], 3),
            Err(FeaturesError::DescriptorLengthMismatch {
                keypoints: 2,
                dimension: 3,
                expected_len: 6,
                actual_len: 5
            })
        );
        assert_eq!(
            Features::new(kps.clone(), vec![0.0, 0.0, 0.0, 0.0, f32::NAN, 0.0], 3),
            Err(FeaturesError::NonFiniteDescriptor {
                keypoint: 1,
                component: 1
            })
        );
        assert_eq!(
            Features::new(kps.clone(), vec![], 0),
            Err(FeaturesError::ZeroDimension)
        );
        let f = Features::new(kps, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3).unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!(f.descriptor(1), Some(&[4.0, 5.0, 6.0][..]));
        assert_eq!(f.descriptor(2), None);
        assert_eq!(f.descriptor(usize::MAX), None);
        assert_eq!(f.iter().count(), 2);
        assert_eq!(f.iter().nth(1).map(|(k, _)| k.position_px[0]), Some(1.0));
    }

    #[test]
    fn matching_rejects_bad_input() {
        let a = Features::empty(64);
        let b = Features::empty(128);
        assert_eq!(
            match_features(&a, &b, MatchOptions::default()),
            Err(MatchError::DimensionMismatch {
                query_dimension: 64,
                train_dimension: 128
            })
        );
        for ratio in [0.0, -1.0, 1.5, f32::NAN] {
            let options = MatchOptions {
                ratio,
                ..MatchOptions::default()
            };
            assert!(matches!(
                match_features(&a, &a, options),
                Err(MatchError::InvalidRatio { .. })
            ));
        }
        let options = MatchOptions {
            max_distance: Some(f32::NAN),
            ..MatchOptions::default()
        };
        assert!(matches!(
            match_features(&a, &a, options),
            Err(MatchError::InvalidMaxDistance { .. })
        ));
        assert_eq!(match_features(&a, &a, MatchOptions::default()), Ok(vec![]));
    }

    #[test]
    fn a_set_matches_itself_one_to_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let f = random_features(&mut rng, 300, 64);
        let matches = match_features(&f, &f, MatchOptions::default()).unwrap();
        assert_eq!(matches.len(), 300);
        for (i, m) in matches.iter().enumerate() {
            assert_eq!((m.query, m.train, m.distance), (i, i, 0.0));
        }
    }

    #[test]
    fn ratio_test_and_cross_check_and_max_distance() {
        // Query 0 is near train 0 only; query 1 is equally near trains 1 and 2 (ambiguous); query
        // 2 is nearest to train 0 too but further than query 0 (fails the cross-check).
        let kp = |x| keypoint(x, true);
        let a = Features::new(
            vec![kp(0.0), kp(1.0), kp(2.0)],
            vec![0.0, 0.0, 5.0, 5.0, 0.3, 0.0],
            2,
        )
        .unwrap();
        let b = Features::new(
            vec![kp(0.0), kp(1.0), kp(2.0)],
            vec![0.1, 0.0, 5.0, 6.0, 5.0, 4.0],
            2,
        )
        .unwrap();
        let no_cross = MatchOptions {
            cross_check: false,
            ..MatchOptions::default()
        };
        let m = match_features(&a, &b, no_cross).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.query, m.train)).collect::<Vec<_>>(),
            [(0, 0), (2, 0)]
        );
        let m = match_features(&a, &b, MatchOptions::default()).unwrap();
        assert_eq!(
            m.iter().map(|m| (m.query, m.train)).collect::<Vec<_>>(),
            [(0, 0)]
        );
        assert!((m[0].distance - 0.1).abs() < 1e-6);
        let tight = MatchOptions {
            max_distance: Some(0.05),
            ..MatchOptions::default()
        };
        assert_eq!(match_features(&a, &b, tight).unwrap(), vec![]);
    }

    #[test]
    fn laplacian_sign_separates_candidates() {
        let a = Features::new(vec![keypoint(0.0, true)], vec![1.0, 1.0], 2).unwrap();
        let b = Features::new(vec![keypoint(0.0, false)], vec![1.0, 1.0], 2).unwrap();
        assert_eq!(
            match_features(&a, &b, MatchOptions::default()).unwrap(),
            vec![]
        );
        let any_sign = MatchOptions {
            same_laplacian_sign_only: false,
            ..MatchOptions::default()
        };
        assert_eq!(match_features(&a, &b, any_sign).unwrap().len(), 1);
    }

    #[test]
    fn matching_is_deterministic() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let a = random_features(&mut rng, 200, 64);
        let b = random_features(&mut rng, 250, 64);
        let options = MatchOptions {
            ratio: 0.95,
            ..MatchOptions::default()
        };
        assert_eq!(
            match_features(&a, &b, options),
            match_features(&a, &b, options)
        );
    }

    proptest! {
        #[test]
        fn blocked_matching_equals_the_plain_reference(
            seed in any::<u64>(),
            n in 0usize..40,
            m in 0usize..40,
            dimension in 1usize..40,
            ratio in 0.5f32..1.0,
            cross_check in any::<bool>(),
            same_laplacian_sign_only in any::<bool>(),
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let a = random_features(&mut rng, n, dimension);
            let b = random_features(&mut rng, m, dimension);
            let options = MatchOptions { ratio, cross_check, max_distance: None, same_laplacian_sign_only };
            let fast = match_features(&a, &b, options).unwrap();
            let slow = reference_matches(&a, &b, options);
            prop_assert_eq!(fast.len(), slow.len());
            for (f, s) in fast.iter().zip(&slow) {
                prop_assert_eq!((f.query, f.train), (s.query, s.train));
                prop_assert!((f.distance - s.distance).abs() <= 1e-5 * (1.0 + s.distance));
            }
        }
    }
}
