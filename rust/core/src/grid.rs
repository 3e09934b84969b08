//! Gridded currents: a 4-D field (time, depth, north, east) of water velocities, read from
//! CF NetCDF files by the field reader that the host registers (the Python package registers
//! one built on xarray), checked here, and interpolated linearly in each axis (trilinear in
//! space, linear in time). See docs/currents.md.
//!
//! The core never parses NetCDF: it asks the registered [`FieldReader`] for arrays already on
//! Shoal's axes (seconds from the episode's time origin, metres down / north / east) and checks
//! everything it is handed (shapes, monotonic finite axes, finite values, size against
//! [`MAX_GRID_VALUES`], coverage of the workspace and the episode).

// The sampler runs in the lane kernel's innermost loop: its pieces are inlined there.
#![allow(clippy::inline_always)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;

/// Largest gridded field accepted: this many stored velocity components (f32) over all the
/// files of a world (4 bytes each: 64 Mi values are 256 MiB).
pub const MAX_GRID_VALUES: usize = 1 << 26;

/// Which of the flow's file lists a world flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// `files` (or `path`): the training fields.
    #[default]
    Train,
    /// `test_files`: the held-out fields.
    Test,
}

/// What to do with missing values (land, below the sea floor, `_FillValue`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LandPolicy {
    /// Refuse the field, naming the file, the variable and the first missing node.
    #[default]
    Error,
    /// Still water at missing nodes, no slip (counted in the field's description); a vehicle
    /// nearest a land node stops (status `Aground`).
    Zero,
    /// Free slip: a land node next to water carries the water's flow along the coast and none
    /// across it (the components along the axes on which it has water neighbours are zero, the
    /// others the neighbours' mean); a vehicle nearest a land node stops (status `Aground`).
    FreeSlip,
}

/// The time origin of an episode in the file: seconds after its first record, or a date.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StartTime {
    Seconds(f64),
    /// An ISO 8601 date and time in the file's calendar, e.g. "2024-03-01T06:00:00".
    Date(String),
}

/// Names of the velocity variables, when the file's `standard_name`s and the common names do
/// not find them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Variables {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub east: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub north: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<String>,
}

impl Variables {
    fn is_empty(&self) -> bool {
        self.east.is_none() && self.north.is_none() && self.up.is_none()
    }
}

/// One field of a flow's list: a file, a glob of files (`daily/2024-03-*.nc`, matched in the
/// file name's folder, sorted), or a list of files: several files are chained along time, in
/// order (checked monotonic and contiguous by the reader).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FileSpec {
    One(String),
    Chain(Vec<String>),
}

impl FileSpec {
    /// The files, in time order.
    pub fn members(&self) -> &[String] {
        match self {
            Self::One(s) => std::slice::from_ref(s),
            Self::Chain(v) => v,
        }
    }
}

/// What the flow does past the last record of its data (only reachable past the episode's
/// duration, which the data must cover: `World.step` beyond it, `shoal run --steps`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Beyond {
    /// The env stops before a step that would fly past the data, with status `beyond_data`.
    #[default]
    Error,
    /// The last record's current holds (the field is frozen).
    Hold,
}

impl Beyond {
    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes &Self
    fn is_error(&self) -> bool {
        *self == Self::Error
    }
}

/// A field summed onto the flow's own (`[[flow.components]]`): tides, Stokes drift, a second
/// product. Interpolated onto the flow's grid (linearly in each axis) at load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Component {
    /// The component's file (or glob, or chain), applied to every field of the flow.
    pub path: FileSpec,
    #[serde(default, skip_serializing_if = "Variables::is_empty")]
    pub variables: Variables,
    /// For a component without depth (surface Stokes drift): its value decays as
    /// exp(−depth / depth_decay) below the surface (m > 0); without it, uniform in depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_decay: Option<f64>,
}

/// `[flow] kind = "gridded"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct GriddedFlow {
    /// One field (shorthand for `files = [path]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<FileSpec>,
    /// The training fields: each env draws one at reset (seeded).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files: Vec<FileSpec>,
    /// Held-out fields, flown instead with `split = "test"`: none may be a training file, by
    /// path, link or content.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub test_files: Vec<FileSpec>,
    #[serde(default)]
    pub split: Split,
    /// Geographic files: the (latitude, longitude) in degrees of the workspace's origin
    /// (x = 0, y = 0). Metric files: the (north, east) in metres of the file's coordinates that
    /// Shoal's origin sits at (default 0, 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_time: Option<StartTime>,
    #[serde(default, skip_serializing_if = "Variables::is_empty")]
    pub variables: Variables,
    #[serde(default)]
    pub land: LandPolicy,
    #[serde(default, skip_serializing_if = "Beyond::is_error")]
    pub beyond: Beyond,
    /// Fields summed onto this one (tides, Stokes drift …).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub components: Vec<Component>,
    /// Each env's episode starts a uniform draw in [0, random_start] s later in the field.
    #[serde(default)]
    pub random_start: f64,
    /// Each env's field is shifted by a uniform draw in ±random_offset (north, east) metres.
    #[serde(default)]
    pub random_offset: [f64; 2],
    /// SHA-256 of each file flown, by its absolute path: filled in at load, checked when given
    /// (a saved world, or a scenario that pins its data).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sha256: BTreeMap<String, String>,
}

impl GriddedFlow {
    /// The files of the split in use.
    pub fn flown(&self) -> &[FileSpec] {
        match self.split {
            Split::Train => &self.files,
            Split::Test => &self.test_files,
        }
    }

    /// The region a field must cover for this workspace and episode length, on Shoal's axes.
    pub fn region(&self, lo: [f64; 3], hi: [f64; 3], duration: f64) -> Region {
        let [dn, de] = self.random_offset;
        Region {
            north: [lo[0] - dn, hi[0] + dn],
            east: [lo[1] - de, hi[1] + de],
            depth: [lo[2], hi[2]],
            time: [0.0, duration + self.random_start],
        }
    }
}

/// What a field must cover (Shoal's axes: m north, m east, m down, s from the time origin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Region {
    pub north: [f64; 2],
    pub east: [f64; 2],
    pub depth: [f64; 2],
    pub time: [f64; 2],
}

/// One field as the reader hands it over.
#[derive(Debug, Clone)]
pub struct RawField {
    /// Seconds from the time origin, increasing (one record: a steady field).
    pub time: Vec<f64>,
    /// Metres, positive down, increasing (one level: no depth structure).
    pub depth: Vec<f64>,
    /// Metres north of Shoal's origin, increasing.
    pub north: Vec<f64>,
    /// Metres east of Shoal's origin, increasing.
    pub east: Vec<f64>,
    /// Velocity (north, east, down) in m/s at every node, C order (time, depth, north, east, 3).
    pub velocity: Vec<f32>,
    /// SHA-256 of the file's bytes (hex).
    pub sha256: String,
    /// A one-line description (variables used, nodes filled as land).
    pub description: String,
    /// Land nodes (missing at some record), C order (depth, north, east); empty: none.
    pub land: Vec<bool>,
}

/// What the core asks of a field reader.
#[derive(Debug, Clone, Serialize)]
pub struct FieldRequest<'a> {
    /// The field's first file, absolute (what messages name).
    pub file: &'a Path,
    /// Its files in time order (one, or a chain), absolute.
    pub files: &'a [PathBuf],
    /// Each of `config.components`' files (absolute), in the same order.
    pub components: &'a [Vec<PathBuf>],
    pub config: &'a GriddedFlow,
    /// The region the field must cover; the reader may cut the file down to it (keeping one
    /// node beyond each side where the file has one).
    pub region: Region,
    /// Most velocity components the reader may hand over for this file.
    pub max_values: usize,
}

impl FieldRequest<'_> {
    /// The flow's configuration as JSON (what a reader in another language parses).
    pub fn config_json(&self) -> String {
        serde_json::to_string(self.config).expect("a flow configuration serialises")
    }
}

/// Reads field files: registered once by the host (see [`set_reader`]).
pub trait FieldReader: Send + Sync {
    /// Read one file for `request`; errors name the file and the variable.
    fn read(&self, request: &FieldRequest<'_>) -> Result<RawField, ScenarioError>;
    /// The SHA-256 (hex) of a file's bytes, when the reader computes one: worlds built from
    /// the same content, configuration and region then share one field in memory.
    fn digest(&self, _file: &Path) -> Result<Option<String>, ScenarioError> {
        Ok(None)
    }
    /// The folder that relative field paths of presets and of TOML text without a folder
    /// resolve against.
    fn data_dir(&self) -> Option<PathBuf> {
        None
    }
}

type Reader = Arc<dyn FieldReader>;

static READER: RwLock<Option<Reader>> = RwLock::new(None);

/// Register the field reader used by every gridded flow from now on.
pub fn set_reader(reader: Arc<dyn FieldReader>) {
    *READER
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(reader);
}

fn reader() -> Result<Reader, ScenarioError> {
    READER
        .read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .clone()
        .ok_or_else(|| {
            ScenarioError::invalid(
                "flow.kind",
                "a gridded flow needs a field reader: the Python package `shoal` registers one \
                 (xarray); the Rust core alone reads no NetCDF",
            )
        })
}

/// One axis of a field: its nodes, and for evenly spaced nodes the step that finds a point's
/// cell without a search.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    nodes: Vec<f64>,
    /// 1 / spacing when the nodes are evenly spaced (to 1e-9 of the spacing), else 0.
    inv_step: f64,
}

impl Axis {
    fn new(nodes: Vec<f64>) -> Self {
        let n = nodes.len();
        let mut inv_step = 0.0;
        if n >= 3 {
            let h = (nodes[n - 1] - nodes[0]) / (n - 1) as f64;
            if (1..n).all(|i| ((nodes[i] - nodes[i - 1]) - h).abs() <= 1e-9 * h) {
                inv_step = 1.0 / h;
            }
        }
        Self { nodes, inv_step }
    }

    /// The nodes (lo, hi) around `q` and the weight of `hi`: hi = lo + 1 on an axis of two or
    /// more nodes (clamped: weight 0 before the first node, 1 after the last), hi = lo = 0 on
    /// an axis of one. Evenly spaced axes guess the cell from the step and correct the guess
    /// against the nodes, so both ways find the same cell and the same weight (the same bits).
    #[inline(always)]
    fn bracket(&self, q: f64) -> (usize, usize, f64) {
        let a = &self.nodes;
        let n = a.len();
        if n == 1 {
            return (0, 0, 0.0);
        }
        // A NaN (a diverged vehicle, which the step flags) takes the edge's value: never an
        // out-of-range search.
        if q.is_nan() || q <= a[0] {
            return (0, 1, 0.0);
        }
        if q >= a[n - 1] {
            return (n - 2, n - 1, 1.0);
        }
        // The cell (lo, lo + 1) with a[lo] ≤ q < a[lo + 1], lo in 0..n − 1.
        let lo = if self.inv_step > 0.0 {
            // The guess is off by at most one cell (rounding near a node; the spacing is even
            // to 1e-9 of itself), which the loops put right.
            let mut i = (((q - a[0]) * self.inv_step) as usize).min(n - 2);
            while i > 0 && a[i] > q {
                i -= 1;
            }
            while i + 2 < n && a[i + 1] <= q {
                i += 1;
            }
            i
        } else {
            a.partition_point(|&x| x <= q) - 1
        };
        (lo, lo + 1, (q - a[lo]) / (a[lo + 1] - a[lo]))
    }
}

/// A field on Shoal's axes, checked.
#[derive(Debug, Clone)]
pub struct GridField {
    time: Axis,
    depth: Axis,
    north: Axis,
    east: Axis,
    values: Vec<f32>,
    strides: [usize; 4],
    /// Land nodes, (depth, north, east) C order; empty: none.
    land: Vec<bool>,
    /// The file it came from and its content hash.
    pub file: PathBuf,
    pub sha256: String,
    pub description: String,
}

fn nz_nn_ne(dims: &[usize; 4]) -> usize {
    dims[1] * dims[2] * dims[3]
}

fn axis(file: &Path, name: &str, a: &[f64]) -> Result<(), ScenarioError> {
    let bad = |m: String| {
        ScenarioError::invalid(
            "flow.files",
            format!("{}: coordinate {name}: {m}", file.display()),
        )
    };
    if a.is_empty() {
        return Err(bad("has no values".into()));
    }
    if let Some(x) = a.iter().find(|x| !x.is_finite()) {
        return Err(bad(format!("holds a non-finite value ({x})")));
    }
    if let Some(i) = (1..a.len()).find(|&i| a[i] <= a[i - 1]) {
        return Err(bad(format!(
            "must be strictly monotonic, but value {i} ({}) does not follow value {} ({})",
            a[i],
            i - 1,
            a[i - 1]
        )));
    }
    Ok(())
}

fn covers(
    file: &Path,
    name: &str,
    a: &[f64],
    need: [f64; 2],
    unit: &str,
) -> Result<(), ScenarioError> {
    // One node: uniform along this axis, nothing to cover.
    if a.len() == 1 || (a[0] <= need[0] + 1e-9 && a[a.len() - 1] >= need[1] - 1e-9) {
        return Ok(());
    }
    Err(ScenarioError::invalid(
        "flow.files",
        format!(
            "{}: the field covers {}–{}{unit} along {name}, but the workspace and the episode \
             need {}–{}{unit} (random offsets and start times included)",
            file.display(),
            a[0],
            a[a.len() - 1],
            need[0],
            need[1],
        ),
    ))
}

impl GridField {
    /// Check a reader's arrays against the region they must cover.
    pub fn new(file: &Path, raw: RawField, region: &Region) -> Result<Self, ScenarioError> {
        for (name, a) in [
            ("time", &raw.time),
            ("depth", &raw.depth),
            ("north", &raw.north),
            ("east", &raw.east),
        ] {
            axis(file, name, a)?;
        }
        let dims = [
            raw.time.len(),
            raw.depth.len(),
            raw.north.len(),
            raw.east.len(),
        ];
        let n = dims.iter().try_fold(3usize, |acc, &d| acc.checked_mul(d));
        if n.is_none_or(|n| n > MAX_GRID_VALUES) {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: a field of {dims:?} nodes × 3 components is more than the limit of \
                     {MAX_GRID_VALUES} values; cut the file down to the workspace and the \
                     episode",
                    file.display()
                ),
            ));
        }
        let n = n.unwrap_or(0);
        if raw.velocity.len() != n {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: {} velocity values for {dims:?} nodes × 3 components",
                    file.display(),
                    raw.velocity.len()
                ),
            ));
        }
        if let Some(i) = raw.velocity.iter().position(|v| !v.is_finite()) {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: velocity value {i} is not finite ({})",
                    file.display(),
                    raw.velocity[i]
                ),
            ));
        }
        let m = crate::limits::MAX_SPEED as f32;
        if let Some(v) = raw.velocity.iter().find(|v| v.abs() > m) {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: a velocity of {v} m/s is beyond ±{m} m/s (wrong units?)",
                    file.display()
                ),
            ));
        }
        if !raw.land.is_empty() && raw.land.len() != nz_nn_ne(&dims) {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: {} land flags for {:?} (depth, north, east) nodes",
                    file.display(),
                    raw.land.len(),
                    &dims[1..]
                ),
            ));
        }
        covers(file, "time", &raw.time, region.time, " s")?;
        covers(file, "north", &raw.north, region.north, " m")?;
        covers(file, "east", &raw.east, region.east, " m")?;
        // Above the shallowest level the shallowest level's current holds (ocean models'
        // top level sits 0.5–1 m down); the deepest point must be covered.
        let deep = [region.depth[1], region.depth[1]];
        covers(file, "depth", &raw.depth, deep, " m")?;
        // Stored time-innermost, (depth, north, east, time, component): the two records and the
        // two east nodes a point needs lie in 48 contiguous bytes, so a sample reads four short
        // runs of memory instead of eight scattered over two time slices.
        let [nt, nz, nn, ne] = dims;
        let mut values = Vec::new();
        values.try_reserve_exact(n).map_err(|_| {
            ScenarioError::Memory(format!("{}: {n} velocity values", file.display()))
        })?;
        values.resize(n, 0.0f32);
        for (i, node) in raw.velocity.chunks_exact(3).enumerate() {
            let (a, rest) = (i / (nz * nn * ne), i % (nz * nn * ne));
            let dst = (rest * nt + a) * 3;
            values[dst..dst + 3].copy_from_slice(node);
        }
        let strides = [3, nn * ne * nt * 3, ne * nt * 3, nt * 3];
        Ok(Self {
            time: Axis::new(raw.time),
            depth: Axis::new(raw.depth),
            north: Axis::new(raw.north),
            east: Axis::new(raw.east),
            values,
            strides,
            land: raw.land,
            file: file.to_path_buf(),
            sha256: raw.sha256,
            description: raw.description,
        })
    }

    /// Nodes per axis (time, depth, north, east).
    pub fn shape(&self) -> [usize; 4] {
        [
            self.time.nodes.len(),
            self.depth.nodes.len(),
            self.north.nodes.len(),
            self.east.nodes.len(),
        ]
    }

    /// Whether the node nearest `p` (north, east, down) is land.
    pub fn on_land(&self, p: [f64; 3]) -> bool {
        if self.land.is_empty() {
            return false;
        }
        let near = |a: &Axis, q: f64| {
            let (lo, hi, w) = a.bracket(q);
            if w < 0.5 { lo } else { hi }
        };
        let (z, n, e) = (
            near(&self.depth, p[2]),
            near(&self.north, p[0]),
            near(&self.east, p[1]),
        );
        let (nn, ne) = (self.north.nodes.len(), self.east.nodes.len());
        self.land[(z * nn + n) * ne + e]
    }

    /// The time of the last record (s on the field's axis), or `None` for a steady field.
    pub fn last_time(&self) -> Option<f64> {
        let t = &self.time.nodes;
        (t.len() > 1).then(|| t[t.len() - 1])
    }

    /// Stored velocity components.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The values of the 16 nodes around (`p`, `t`) — corner k = ((time · 2 + depth) · 2 +
    /// north) · 2 + east, each (north, east, down) — and the weights of the second node along
    /// time, depth, north and east; clamped to the grid's edges. Stored time-innermost, the
    /// two records of a node are one run of six values: eight runs in all.
    #[inline(always)]
    pub fn gather(&self, p: [f64; 3], t: f64) -> ([[f64; 3]; 16], [f64; 4]) {
        let cell = self.cell([t, p[2], p[0], p[1]]);
        (self.nodes_of(&cell), cell.map(|(_, _, w)| w))
    }

    fn axes(&self) -> [&Axis; 4] {
        [&self.time, &self.depth, &self.north, &self.east]
    }

    /// The bracket (lo, hi, weight) of a point (time, depth, north, east) along each axis.
    #[inline(always)]
    fn cell(&self, at: [f64; 4]) -> [(usize, usize, f64); 4] {
        let axes = self.axes();
        std::array::from_fn(|a| axes[a].bracket(at[a]))
    }

    /// The 16 node values of a cell, [`GridField::gather`]'s order.
    #[inline(always)]
    fn nodes_of(&self, cell: &[(usize, usize, f64); 4]) -> [[f64; 3]; 16] {
        let [(t0, t1, _), (z0, z1, _), (x0, x1, _), (y0, y1, _)] = *cell;
        let s = self.strides;
        let mut out = [[0.0; 3]; 16];
        let dt = (t1 - t0) * s[0];
        for (zb, z) in [z0, z1].into_iter().enumerate() {
            for (xb, x) in [x0, x1].into_iter().enumerate() {
                for (yb, y) in [y0, y1].into_iter().enumerate() {
                    let base = z * s[1] + x * s[2] + y * s[3] + t0 * s[0];
                    let k = (zb << 2) | (xb << 1) | yb;
                    let first = &self.values[base..base + 3];
                    let second = &self.values[base + dt..base + dt + 3];
                    for c in 0..3 {
                        out[k][c] = f64::from(first[c]);
                        out[k + 8][c] = f64::from(second[c]);
                    }
                }
            }
        }
        out
    }

    /// Velocity (north, east, down) at `p` (x north, y east, z down, m) and time `t` (s):
    /// linear in each axis between the nodes around the point, the edge values beyond the
    /// grid (constant extrapolation).
    #[inline(always)]
    pub fn sample(&self, p: [f64; 3], t: f64) -> [f64; 3] {
        let (vals, w) = self.gather(p, t);
        blend(&vals, w)
    }
}

/// The interpolation between the 16 corners' values ([`GridField::gather`]'s order) with the
/// weights (time, depth, north, east): along east first, then north, depth, time. Generic, so
/// the lane kernel runs the very same operations on N lanes (the same bits as one point).
#[inline(always)]
pub fn blend<T>(v: &[[T; 3]; 16], w: [T; 4]) -> [T; 3]
where
    T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T> + std::ops::Mul<Output = T>,
{
    let lerp = |a: T, b: T, w: T| a + (b - a) * w;
    let mix =
        |p: [T; 3], q: [T; 3], w: T| -> [T; 3] { std::array::from_fn(|c| lerp(p[c], q[c], w)) };
    let row = |k: usize| mix(v[k], v[k + 1], w[3]);
    let plane = |k: usize| mix(row(k), row(k + 2), w[2]);
    let cube = |k: usize| mix(plane(k), plane(k + 4), w[1]);
    mix(cube(0), cube(8), w[0])
}

/// A lane's last cell: the values of its 16 nodes and the cell's bounds along each axis, so
/// the next sample in the same cell (the next RK stage, the next physics step) reads no node.
/// Bounds are NaN along an axis where the last sample was clamped (never reused); an axis of
/// one node takes any point. A cache only saves work: a sample from it has the same bits.
#[derive(Debug, Clone)]
pub struct CellCache {
    field: usize,
    bounds: [[f64; 2]; 4],
    single: [bool; 4],
    /// The cell's node values, [`GridField::gather`]'s order.
    pub vals: [[f64; 3]; 16],
}

impl Default for CellCache {
    fn default() -> Self {
        Self {
            field: usize::MAX,
            bounds: [[f64::NAN; 2]; 4],
            single: [false; 4],
            vals: [[0.0; 3]; 16],
        }
    }
}

impl CellCache {
    /// The weights of (time, depth, north, east) when the point lies in the cached cell.
    #[inline(always)]
    fn weights(&self, field: usize, q: [f64; 4]) -> Option<[f64; 4]> {
        if field != self.field {
            return None;
        }
        let mut w = [0.0; 4];
        for a in 0..4 {
            if self.single[a] {
                continue;
            }
            let [lo, hi] = self.bounds[a];
            // Axis::bracket's interior case, the same formula (NaN bounds never match).
            if !(lo <= q[a] && q[a] < hi) {
                return None;
            }
            w[a] = (q[a] - lo) / (hi - lo);
        }
        Some(w)
    }
}

/// The fields of a gridded flow, one per file of the split flown.
#[derive(Debug, Clone)]
pub struct GridFields {
    pub fields: Vec<Arc<GridField>>,
    pub random_start: f64,
    pub random_offset: [f64; 2],
    pub beyond: Beyond,
}

impl GridFields {
    /// Velocity for window `w` = (time offset s, north offset m, east offset m, field index).
    #[inline(always)]
    pub fn velocity(&self, p: [f64; 3], t: f64, w: &[f64; 4]) -> [f64; 3] {
        let (f, q, t) = self.locate(p, t, w);
        f.sample(q, t)
    }

    /// The weights of (`p`, `t`) under window `w`, the node values left in `cache.vals`: from
    /// the cache when the point is still in its cell, else gathered (and cached).
    #[inline(always)]
    pub fn gather_cached(
        &self,
        cache: &mut CellCache,
        p: [f64; 3],
        t: f64,
        w: &[f64; 4],
    ) -> [f64; 4] {
        let i = (w[3] as usize).min(self.fields.len() - 1);
        let (f, q, t) = self.locate(p, t, w);
        let at = [t, q[2], q[0], q[1]];
        if let Some(weights) = cache.weights(i, at) {
            return weights;
        }
        let cell = f.cell(at);
        cache.vals = f.nodes_of(&cell);
        cache.field = i;
        for (a, axis) in f.axes().into_iter().enumerate() {
            let n = axis.nodes.len();
            cache.single[a] = n == 1;
            let (lo, hi, _) = cell[a];
            let interior = n > 1 && at[a] >= axis.nodes[0] && at[a] < axis.nodes[n - 1];
            cache.bounds[a] = if interior {
                [axis.nodes[lo], axis.nodes[hi]]
            } else {
                [f64::NAN; 2]
            };
        }
        cell.map(|(_, _, w)| w)
    }

    /// Whether a vehicle at `p` under window `w` is nearest a land node of its field.
    pub fn aground(&self, p: [f64; 3], w: &[f64; 4]) -> bool {
        let (f, q, _) = self.locate(p, 0.0, w);
        f.on_land(q)
    }

    /// Whether flying to time `t` under window `w` would pass the last record of its field
    /// while the flow refuses to (`beyond = "error"`).
    pub fn ends_before(&self, t: f64, w: &[f64; 4]) -> bool {
        let i = (w[3] as usize).min(self.fields.len() - 1);
        self.beyond == Beyond::Error
            && self.fields[i]
                .last_time()
                .is_some_and(|last| t + w[0] > last + 1e-9 * last.abs().max(1.0))
    }

    /// The field, the position and the time in it that window `w` maps (`p`, `t`) to.
    #[inline(always)]
    pub fn locate(&self, p: [f64; 3], t: f64, w: &[f64; 4]) -> (&GridField, [f64; 3], f64) {
        let i = (w[3] as usize).min(self.fields.len() - 1);
        (&self.fields[i], [p[0] + w[1], p[1] + w[2], p[2]], t + w[0])
    }
}

/// Whether a file name is a glob pattern (`*`, `?` or `[…]` in its last component).
fn is_pattern(name: &str) -> bool {
    Path::new(name)
        .file_name()
        .and_then(|f| f.to_str())
        .is_some_and(|f| f.contains(['*', '?', '[']))
}

/// Shell-style matching of one file name: `*` any run, `?` one character, `[abc]`/`[a-z]`
/// (`[!…]` negated) one of a set.
fn matches(pattern: &[char], name: &[char]) -> bool {
    match pattern.first() {
        None => name.is_empty(),
        Some('*') => (0..=name.len()).any(|i| matches(&pattern[1..], &name[i..])),
        Some('?') => !name.is_empty() && matches(&pattern[1..], &name[1..]),
        Some('[') => {
            let Some(end) = pattern
                .iter()
                .skip(2)
                .position(|&c| c == ']')
                .map(|i| i + 2)
            else {
                return name.first() == Some(&'[') && matches(&pattern[1..], &name[1..]);
            };
            let Some(&c) = name.first() else {
                return false;
            };
            let (neg, set) = match pattern[1] {
                '!' | '^' => (true, &pattern[2..end]),
                _ => (false, &pattern[1..end]),
            };
            let mut hit = false;
            let mut i = 0;
            while i < set.len() {
                if i + 2 < set.len() && set[i + 1] == '-' {
                    hit |= set[i] <= c && c <= set[i + 2];
                    i += 3;
                } else {
                    hit |= set[i] == c;
                    i += 1;
                }
            }
            hit != neg && matches(&pattern[end + 1..], &name[1..])
        }
        Some(&p) => name.first() == Some(&p) && matches(&pattern[1..], &name[1..]),
    }
}

/// Whether a path is a field a reader can open: a file, or a Zarr store (a folder).
fn is_field(p: &Path) -> bool {
    p.is_file() || (p.is_dir() && p.extension().is_some_and(|e| e == "zarr"))
}

/// Resolve a field path: absolute as given; relative against the scenario's folder, then
/// against the reader's data folder (where the shipped fields live; presets and text without a
/// folder have only that). A glob resolves to the files it matches in the first folder where
/// it matches any, sorted by name.
fn resolve(
    name: &str,
    base_dir: Option<&Path>,
    reader: &Reader,
    field: &str,
) -> Result<Vec<PathBuf>, ScenarioError> {
    let p = Path::new(name);
    let candidates: Vec<PathBuf> = if p.is_absolute() {
        vec![p.to_path_buf()]
    } else {
        base_dir
            .into_iter()
            .map(Path::to_path_buf)
            .chain(reader.data_dir())
            .map(|d| d.join(p))
            .collect()
    };
    if candidates.is_empty() {
        return Err(ScenarioError::invalid(
            field,
            format!("{name:?} is relative and there is no folder to resolve it against"),
        ));
    }
    let absolute = |c: &Path| std::path::absolute(c).unwrap_or_else(|_| c.to_path_buf());
    if is_pattern(name) {
        for c in &candidates {
            let (Some(dir), Some(pat)) = (c.parent(), c.file_name().and_then(|f| f.to_str()))
            else {
                continue;
            };
            let pat: Vec<char> = pat.chars().collect();
            let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.path())
                .filter(|f| {
                    f.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| matches(&pat, &n.chars().collect::<Vec<_>>()))
                        && is_field(f)
                })
                .map(|f| absolute(&f))
                .collect();
            if !found.is_empty() {
                found.sort();
                if found.len() > MAX_FILES {
                    return Err(ScenarioError::invalid(
                        field,
                        format!(
                            "{name:?} matches {} files, more than the limit of {MAX_FILES}",
                            found.len()
                        ),
                    ));
                }
                return Ok(found);
            }
        }
        return Err(ScenarioError::invalid(
            field,
            format!(
                "no field file matches {name:?} (looked in {})",
                candidates
                    .iter()
                    .filter_map(|c| c.parent().map(|d| d.display().to_string()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    match candidates.iter().find(|c| is_field(c)) {
        Some(c) => Ok(vec![absolute(c)]),
        None => Err(ScenarioError::invalid(
            field,
            format!(
                "no field file {name:?} (looked for {})",
                candidates
                    .iter()
                    .map(|c| c.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

/// Apply `fix` to a string, or to the strings of an array of strings and arrays of strings
/// (chains), at any depth.
fn walk(v: &mut toml::Value, fix: &dyn Fn(&mut String)) {
    match v {
        toml::Value::String(s) => fix(s),
        toml::Value::Array(a) => a.iter_mut().for_each(|v| walk(v, fix)),
        _ => {}
    }
}

/// In a base file's `[flow]` table, make the relative field paths that exist next to the file
/// absolute (the base's own files resolve against its folder, like its vehicle files).
pub(crate) fn absolutize(flow: &mut toml::Table, dir: &Path) {
    if flow.get("kind").and_then(toml::Value::as_str) != Some("gridded") {
        return;
    }
    let fix = |s: &mut String| {
        let p = Path::new(s.as_str());
        let j = dir.join(p);
        let here = is_field(&j) || (is_pattern(s) && j.parent().is_some_and(Path::is_dir));
        if p.is_relative() && here {
            *s = j.display().to_string();
        }
    };
    for key in ["path", "files", "test_files"] {
        if let Some(v) = flow.get_mut(key) {
            walk(v, &fix);
        }
    }
    if let Some(toml::Value::Array(parts)) = flow.get_mut("components") {
        for part in parts {
            if let Some(v) = part.get_mut("path") {
                walk(v, &fix);
            }
        }
    }
    if let Some(toml::Value::Table(pins)) = flow.get_mut("sha256") {
        let old = std::mem::take(pins);
        for (mut k, v) in old {
            fix(&mut k);
            pins.insert(k, v);
        }
    }
}

fn check_config(g: &GriddedFlow) -> Result<(), ScenarioError> {
    let big = crate::limits::MAX_MAGNITUDE;
    crate::limits::check_range("flow.random_start", g.random_start, 0.0, big, " s")?;
    for (i, &o) in g.random_offset.iter().enumerate() {
        crate::limits::check_range(&format!("flow.random_offset[{i}]"), o, 0.0, big, " m")?;
    }
    if let Some(o) = g.origin {
        for (i, &x) in o.iter().enumerate() {
            crate::limits::check_range(&format!("flow.origin[{i}]"), x, -big, big, "")?;
        }
    }
    if let Some(StartTime::Seconds(s)) = g.start_time {
        crate::limits::check_range("flow.start_time", s, -1e12, 1e12, " s")?;
    }
    Ok(())
}

/// Most files a flow lists (over its fields' chains, its test fields and its components).
pub const MAX_FILES: usize = 1024;

/// Fields already in memory, by content and request: worlds built from the same files,
/// configuration and region (vector envs of Gymnasium envs, resets, tests) share one copy.
/// Held weakly: a field lives as long as a world flies it.
static SHARED: std::sync::Mutex<Vec<(String, std::sync::Weak<GridField>)>> =
    std::sync::Mutex::new(Vec::new());

fn shared(key: &str) -> Option<Arc<GridField>> {
    let mut cache = SHARED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    cache.retain(|(_, w)| w.strong_count() > 0);
    cache
        .iter()
        .find(|(k, _)| k == key)
        .and_then(|(_, w)| w.upgrade())
}

fn share(key: String, field: &Arc<GridField>) {
    SHARED
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .push((key, Arc::downgrade(field)));
}

/// Whether two files hold the same bytes (files of equal size only are read).
fn same_content(a: &Path, b: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    if std::fs::metadata(a)?.len() != std::fs::metadata(b)?.len() {
        return Ok(false);
    }
    let (mut fa, mut fb) = (std::fs::File::open(a)?, std::fs::File::open(b)?);
    let (mut ba, mut bb) = (vec![0u8; 1 << 20], vec![0u8; 1 << 20]);
    loop {
        let n = fa.read(&mut ba)?;
        if n == 0 {
            return Ok(true);
        }
        fb.read_exact(&mut bb[..n])?;
        if ba[..n] != bb[..n] {
            return Ok(false);
        }
    }
}

/// Refuse held-out fields that are training fields under another name: the same file by a
/// resolved real path (`..`, symlinks, hard links) or by content (a copy).
fn check_held_out(train: &[FileSpec], test: &[FileSpec]) -> Result<(), ScenarioError> {
    let real = |f: &String| std::fs::canonicalize(f).unwrap_or_else(|_| PathBuf::from(f));
    let trained: Vec<(&String, PathBuf)> = train
        .iter()
        .flat_map(FileSpec::members)
        .map(|f| (f, real(f)))
        .collect();
    for t in test.iter().flat_map(FileSpec::members) {
        let rt = real(t);
        for (f, rf) in &trained {
            let why = if rt == *rf {
                Some("is the same file as")
            } else if rt.is_file() && rf.is_file() && same_content(&rt, rf).unwrap_or(false) {
                Some("holds the same bytes as")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(ScenarioError::invalid(
                    "flow.test_files",
                    format!(
                        "{t} {why} the training file {f}: held-out fields must not be trained on"
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Resolve a list of fields (globs expanded; a glob of several files becomes a chain).
fn resolve_all(
    list: &mut [FileSpec],
    name: &str,
    base_dir: Option<&Path>,
    reader: &Reader,
) -> Result<(), ScenarioError> {
    for (i, spec) in list.iter_mut().enumerate() {
        let mut out = Vec::new();
        for (j, f) in spec.members().iter().enumerate() {
            let field = match spec {
                FileSpec::One(_) => format!("{name}[{i}]"),
                FileSpec::Chain(_) => format!("{name}[{i}][{j}]"),
            };
            out.extend(
                resolve(f, base_dir, reader, &field)?
                    .into_iter()
                    .map(|p| p.display().to_string()),
            );
        }
        *spec = if out.len() == 1 {
            FileSpec::One(out.remove(0))
        } else {
            FileSpec::Chain(out)
        };
    }
    Ok(())
}

/// Resolve the files of a gridded flow, read them through the registered reader and check
/// them; the configuration comes back self-contained (absolute paths, globs expanded, `path`
/// folded into `files`, every file's SHA-256 pinned).
pub fn load(
    g: &mut GriddedFlow,
    base_dir: Option<&Path>,
    lo: [f64; 3],
    hi: [f64; 3],
    duration: f64,
) -> Result<GridFields, ScenarioError> {
    check_config(g)?;
    if let Some(p) = g.path.take() {
        if !g.files.is_empty() {
            return Err(ScenarioError::invalid(
                "flow.path",
                "give either `path` or `files`, not both",
            ));
        }
        g.files = vec![p];
    }
    if g.files.is_empty() {
        return Err(ScenarioError::invalid(
            "flow.files",
            "a gridded flow needs `path = \"field.nc\"` or `files = [...]`",
        ));
    }
    if g.split == Split::Test && g.test_files.is_empty() {
        return Err(ScenarioError::invalid(
            "flow.test_files",
            "split = \"test\" needs held-out `test_files`",
        ));
    }
    let reader = reader()?;
    resolve_all(&mut g.files, "flow.files", base_dir, &reader)?;
    resolve_all(&mut g.test_files, "flow.test_files", base_dir, &reader)?;
    for (i, c) in g.components.iter_mut().enumerate() {
        let mut one = [c.path.clone()];
        resolve_all(
            &mut one,
            &format!("flow.components[{i}].path"),
            base_dir,
            &reader,
        )?;
        let [p] = one;
        c.path = p;
    }
    let listed = g
        .files
        .iter()
        .chain(&g.test_files)
        .chain(g.components.iter().map(|c| &c.path))
        .map(|f| f.members().len())
        .sum::<usize>();
    if listed > MAX_FILES {
        return Err(ScenarioError::invalid(
            "flow.files",
            format!("{listed} files, more than the limit of {MAX_FILES}"),
        ));
    }
    check_held_out(&g.files, &g.test_files)?;
    // Pins given with relative paths resolve like the files.
    let mut pins = BTreeMap::new();
    for (k, v) in std::mem::take(&mut g.sha256) {
        let p = Path::new(&k);
        let key = if p.is_absolute() {
            k.clone()
        } else {
            match base_dir
                .map(|d| d.join(p))
                .or_else(|| reader.data_dir().map(|d| d.join(p)))
            {
                Some(a) => std::path::absolute(&a).unwrap_or(a).display().to_string(),
                None => k.clone(),
            }
        };
        pins.insert(key, v);
    }
    let region = g.region(lo, hi, duration);
    let components: Vec<Vec<PathBuf>> = g
        .components
        .iter()
        .map(|c| c.path.members().iter().map(PathBuf::from).collect())
        .collect();
    let mut unpinned = g.clone();
    unpinned.sha256.clear();
    let config = serde_json::to_string(&unpinned).expect("a flow configuration serialises");
    let mut budget = MAX_GRID_VALUES;
    let mut fields = Vec::new();
    for spec in g.flown().to_vec() {
        let files: Vec<PathBuf> = spec.members().iter().map(PathBuf::from).collect();
        let path = files[0].clone();
        // The content of every file this field is made of, checked against the pins.
        let mut digests = Vec::new();
        for f in files.iter().chain(components.iter().flatten()) {
            let key = f.display().to_string();
            let Some(d) = reader.digest(f)? else {
                digests.clear();
                break;
            };
            check_pin(&pins, &key, &d)?;
            digests.push(d);
        }
        let key =
            (!digests.is_empty()).then(|| format!("{}|{config}|{region:?}", digests.join(",")));
        let field = if let Some(f) = key.as_deref().and_then(shared) {
            f
        } else {
            let request = FieldRequest {
                file: &path,
                files: &files,
                components: &components,
                config: g,
                region,
                max_values: budget,
            };
            let raw = reader.read(&request)?;
            if files.len() == 1 && components.is_empty() {
                check_pin(&pins, &spec.members()[0], &raw.sha256)?;
            }
            let f = Arc::new(GridField::new(&path, raw, &region)?);
            if let Some(k) = key {
                share(k, &f);
            }
            f
        };
        if field.len() > budget {
            return Err(ScenarioError::invalid(
                "flow.files",
                format!(
                    "{}: the fields of this flow hold more than the limit of {MAX_GRID_VALUES} \
                     values together; cut the files down to the workspace and the episode",
                    path.display()
                ),
            ));
        }
        budget -= field.len();
        for (f, d) in files
            .iter()
            .chain(components.iter().flatten())
            .zip(&digests)
        {
            pins.insert(f.display().to_string(), d.clone());
        }
        if digests.is_empty() && files.len() == 1 {
            pins.insert(spec.members()[0].clone(), field.sha256.clone());
        }
        fields.push(field);
    }
    g.sha256 = pins;
    Ok(GridFields {
        fields,
        random_start: g.random_start,
        random_offset: g.random_offset,
        beyond: g.beyond,
    })
}

fn check_pin(
    pins: &BTreeMap<String, String>,
    file: &str,
    digest: &str,
) -> Result<(), ScenarioError> {
    match pins.get(file) {
        Some(want) if !want.eq_ignore_ascii_case(digest) => Err(ScenarioError::invalid(
            "flow.sha256",
            format!(
                "{file} changed since it was pinned (SHA-256 {digest} ≠ {want}): restore the \
                 file or build a new world from the scenario"
            ),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn linear(t: &[f64], z: &[f64], x: &[f64], y: &[f64]) -> RawField {
        let mut v = Vec::new();
        for &a in t {
            for &b in z {
                for &c in x {
                    for &d in y {
                        v.push((0.01 * a + 0.02 * b - 0.003 * c + 0.004 * d) as f32);
                        v.push((0.5 - 0.001 * c) as f32);
                        v.push((0.0001 * b) as f32);
                    }
                }
            }
        }
        RawField {
            time: t.to_vec(),
            depth: z.to_vec(),
            north: x.to_vec(),
            east: y.to_vec(),
            velocity: v,
            sha256: "0".into(),
            description: String::new(),
            land: Vec::new(),
        }
    }

    fn region() -> Region {
        Region {
            north: [0.0, 10.0],
            east: [0.0, 10.0],
            depth: [0.0, 5.0],
            time: [0.0, 3.0],
        }
    }

    /// A small linear field on uneven axes (east has two nodes).
    fn small() -> GridField {
        let raw = linear(
            &[0.0, 2.0, 5.0],
            &[0.0, 1.0, 7.0],
            &[-1.0, 4.0, 11.0],
            &[0.0, 10.0],
        );
        GridField::new(Path::new("x.nc"), raw, &region()).unwrap()
    }

    #[test]
    fn linear_fields_interpolate_exactly_and_clamp_outside() {
        let f = small();
        let v = f.sample([3.0, 2.5, 4.0], 1.5);
        let want = 0.01 * 1.5 + 0.02 * 4.0 - 0.003 * 3.0 + 0.004 * 2.5;
        assert!((v[0] - want).abs() < 1e-6, "{v:?}");
        assert!((v[1] - (0.5 - 0.003)).abs() < 1e-6);
        // Beyond the grid: the edge's values.
        assert_eq!(
            f.sample([3.0, 2.5, 4.0], 9.0),
            f.sample([3.0, 2.5, 4.0], 5.0)
        );
        assert_eq!(
            f.sample([50.0, 2.5, 4.0], 1.0),
            f.sample([11.0, 2.5, 4.0], 1.0)
        );
    }

    #[test]
    fn a_non_finite_point_gets_finite_edge_values_on_even_and_uneven_axes() {
        let f = small();
        for (p, t) in [
            ([f64::NAN, 2.0, 3.0], 1.0),
            ([1.0, 2.0, f64::NAN], f64::NAN),
        ] {
            assert!(f.sample(p, t).iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn bad_grids_are_refused_naming_the_file() {
        let mut raw = linear(&[0.0, 5.0], &[0.0, 7.0], &[0.0, 11.0], &[0.0, 10.0]);
        raw.north = vec![0.0, 0.0];
        let e = GridField::new(Path::new("a.nc"), raw, &region()).unwrap_err();
        assert!(
            e.to_string().contains("a.nc") && e.to_string().contains("monotonic"),
            "{e}"
        );
        let mut raw = linear(&[0.0, 5.0], &[0.0, 7.0], &[0.0, 11.0], &[0.0, 10.0]);
        raw.velocity[4] = f32::NAN;
        let e = GridField::new(Path::new("a.nc"), raw, &region()).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        let raw = linear(&[0.0, 5.0], &[0.0, 7.0], &[2.0, 11.0], &[0.0, 10.0]);
        let e = GridField::new(Path::new("a.nc"), raw, &region()).unwrap_err();
        assert!(e.to_string().contains("covers 2–11 m along north"), "{e}");
        let raw = linear(&[0.0, 2.0], &[0.0, 7.0], &[0.0, 11.0], &[0.0, 10.0]);
        let e = GridField::new(Path::new("a.nc"), raw, &region()).unwrap_err();
        assert!(e.to_string().contains("along time"), "{e}");
    }

    #[test]
    fn globs_match_like_the_shell() {
        let m = |p: &str, n: &str| {
            matches(
                &p.chars().collect::<Vec<_>>(),
                &n.chars().collect::<Vec<_>>(),
            )
        };
        assert!(m("day_*.nc", "day_01.nc") && m("day_*.nc", "day_.nc"));
        assert!(!m("day_*.nc", "day_01.nc4") && !m("day_*.nc", "night_01.nc"));
        assert!(m("d?.nc", "d1.nc") && !m("d?.nc", "d10.nc"));
        assert!(m("d[0-2].nc", "d1.nc") && !m("d[0-2].nc", "d3.nc"));
        assert!(m("d[!0-2].nc", "d3.nc") && !m("d[!0-2].nc", "d1.nc"));
        assert!(m("[ab]*", "b.nc") && !m("[ab]*", "c.nc"));
        assert!(is_pattern("x/d_*.nc") && !is_pattern("x*/d.nc") && !is_pattern("d.nc"));
    }

    #[test]
    fn a_held_out_file_may_not_be_a_training_file_under_another_name() {
        let dir = std::env::temp_dir().join(format!("shoal-held-out-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let f = |n: &str| dir.join(n).display().to_string();
        std::fs::write(f("a.nc"), b"field a").unwrap();
        std::fs::write(f("b.nc"), b"field b").unwrap();
        std::fs::write(f("copy.nc"), b"field a").unwrap();
        let _ = std::fs::remove_file(f("link.nc"));
        std::os::unix::fs::symlink(f("a.nc"), f("link.nc")).unwrap();
        let train = [FileSpec::One(f("a.nc"))];
        let held = |n: &str| check_held_out(&train, &[FileSpec::One(f(n))]);
        assert!(held("b.nc").is_ok());
        for (name, why) in [
            ("sub/../a.nc", "is the same file as"),
            ("link.nc", "is the same file as"),
            ("copy.nc", "holds the same bytes as"),
        ] {
            let err = held(name).unwrap_err().to_string();
            assert!(err.contains(why), "{name}: {err}");
        }
        // A chain is checked file by file.
        let chain = [FileSpec::Chain(vec![f("b.nc"), f("copy.nc")])];
        assert!(check_held_out(&train, &chain).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_field_ends_at_its_last_record_unless_it_holds() {
        let field = Arc::new(small());
        let last = field.last_time().unwrap();
        let mut g = GridFields {
            fields: vec![field],
            random_start: 0.0,
            random_offset: [0.0; 2],
            beyond: Beyond::Error,
        };
        let w = [0.5, 0.0, 0.0, 0.0]; // this env starts 0.5 s into the field
        assert!(!g.ends_before(last - 0.5, &w));
        assert!(g.ends_before(last - 0.4, &w));
        g.beyond = Beyond::Hold;
        assert!(!g.ends_before(last + 100.0, &w));
    }
}
