//! Scenarios as data: TOML read with serde (`deny_unknown_fields`), validated with messages that
//! name the field, compiled into the models the world steps. Presets are TOML files under
//! `scenarios/`, embedded at build time.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::actuation::{ActuationConfig, Actuator};
use crate::control::set::ControllerSet;
use crate::control::{ControllerConfig, ControllerKind};
use crate::disturbance::DisturbanceConfig;
use crate::error::ScenarioError;
use crate::flow::{Flow, FlowConfig};
use crate::formation::FormationConfig;
use crate::limits;
use crate::metrics::MetricsConfig;
use crate::path::{Path as LeaderPath, PathConfig};
use crate::vehicle::{VehicleModel, VehicleParams};

/// Scenario presets shipped with Shoal: (name, TOML text).
pub const SCENARIO_PRESETS: &[(&str, &str)] = &[
    ("paper", include_str!("../../../scenarios/paper.toml")),
    (
        "paper_wrench",
        include_str!("../../../scenarios/paper_wrench.toml"),
    ),
    (
        "paper_torpedo",
        include_str!("../../../scenarios/paper_torpedo.toml"),
    ),
    ("ocean", include_str!("../../../scenarios/ocean.toml")),
    ("ocean_v3", include_str!("../../../scenarios/ocean_v3.toml")),
    (
        "still_water",
        include_str!("../../../scenarios/still_water.toml"),
    ),
    (
        "current_step",
        include_str!("../../../scenarios/current_step.toml"),
    ),
    ("gridded", include_str!("../../../scenarios/gridded.toml")),
    (
        "paper_noisy",
        include_str!("../../../scenarios/paper_noisy.toml"),
    ),
    (
        "paper_lauv",
        include_str!("../../../scenarios/paper_lauv.toml"),
    ),
    (
        "ocean_gridded",
        include_str!("../../../scenarios/ocean_gridded.toml"),
    ),
    (
        "ocean_gridded_test",
        include_str!("../../../scenarios/ocean_gridded_test.toml"),
    ),
    ("swarm", include_str!("../../../scenarios/swarm.toml")),
];

/// The sections of a scenario besides `name`, `description` and `[[vehicles]]`, in the
/// order a resolved scenario writes them: the ones `Scenario::derive` may drop.
pub const SECTIONS: &[&str] = &[
    "time",
    "workspace",
    "actuation",
    "flow",
    "disturbance",
    "path",
    "formation",
    "controller",
    "metrics",
    "sensors",
    "randomize",
    "acoustic",
    "navigation",
];

/// Vehicle presets shipped with Shoal: (name, TOML text).
pub const VEHICLE_PRESETS: &[(&str, &str)] = &[
    (
        "lauv",
        include_str!("../../../scenarios/vehicles/lauv.toml"),
    ),
    (
        "lauv_paper",
        include_str!("../../../scenarios/vehicles/lauv_paper.toml"),
    ),
    (
        "remus100",
        include_str!("../../../scenarios/vehicles/remus100.toml"),
    ),
];

fn parse<T: for<'de> Deserialize<'de>>(text: &str, origin: &str) -> Result<T, ScenarioError> {
    if text.len() > limits::MAX_TEXT_BYTES {
        return Err(ScenarioError::Parse {
            origin: origin.to_string(),
            message: format!(
                "{} bytes of TOML, more than the limit of {} (shoal._core.MAX_TEXT_BYTES)",
                text.len(),
                limits::MAX_TEXT_BYTES
            ),
        });
    }
    let de = toml::Deserializer::parse(text).map_err(|e| parse_error(&e, text, origin, None))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        // Only on an error: the tree again, for a tagged section's own fields.
        let tree = toml::from_str::<toml::Table>(text).ok();
        let at = schema_location(e.path(), e.inner().message(), tree.as_ref());
        parse_error(e.inner(), text, origin, Some(at))
    })
}

/// Where in the schema a deserialisation error is: the field as validation names it
/// (`acoustic.period`, `vehicles[1].params.fins[0].lift_constant`), and for an internally
/// tagged section (`[actuation]`, read whole by serde, so the path stops at it) the error of
/// its mode's own fields, which names the field inside. An unknown, missing or duplicate
/// field's path is the table it is (not) in: its message says which, so no field is named.
#[derive(Debug, Default)]
struct SchemaLocation {
    field: Option<String>,
    message: Option<String>,
}

fn schema_location(
    path: &serde_path_to_error::Path,
    message: &str,
    tree: Option<&toml::Table>,
) -> SchemaLocation {
    let of_a_table = ["unknown field", "missing field", "duplicate field"]
        .iter()
        .any(|m| message.starts_with(m));
    if of_a_table {
        return SchemaLocation::default();
    }
    let field = crate::error::schema_path(path);
    if field.as_deref() == Some("actuation") {
        let inner = tree
            .and_then(|t| t.get("actuation"))
            .and_then(toml::Value::as_table)
            .and_then(crate::actuation::ActuationConfig::locate_error);
        if let Some((sub, message)) = inner {
            return SchemaLocation {
                field: Some(format!("actuation.{sub}")),
                message,
            };
        }
    }
    SchemaLocation {
        field,
        message: None,
    }
}

/// Deserialise a merged tree (`base` resolved). Its values have no place in a file, so on an
/// error the tree is written out and read again to find the section the error is in.
fn from_merged<T: for<'de> Deserialize<'de>>(
    merged: &toml::Table,
    origin: &str,
) -> Result<T, ScenarioError> {
    let e = match serde_path_to_error::deserialize::<_, T>(merged.clone()) {
        Ok(v) => return Ok(v),
        Err(e) => e,
    };
    let at = schema_location(e.path(), e.inner().message(), Some(merged));
    let e = e.into_inner();
    let located = toml::to_string(merged)
        .ok()
        .and_then(|text| toml::from_str::<T>(&text).err().map(|e| (text, e)));
    let section = located.and_then(|(text, e)| {
        let start = e.span()?.start.min(text.len());
        let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
        // The last table header at or before the error's line, quoted only if it is one of
        // Shoal's own sections (a header of a preset), never a name from the file.
        let header = text[..line_end]
            .lines()
            .rev()
            .map(str::trim)
            .find(|l| l.starts_with('['))?;
        let path = header.trim_matches(|c| c == '[' || c == ']').trim();
        is_shoal_section(path).then(|| format!("[{path}]"))
    });
    let message = redact_message(at.message.as_deref().unwrap_or(e.message()).trim_end());
    let place = match (section, at.field) {
        (Some(s), Some(f)) => format!("in {s}, field `{f}`: "),
        (Some(s), None) => format!("in {s}: "),
        (None, Some(f)) => format!("field `{f}`: "),
        (None, None) => String::new(),
    };
    Err(ScenarioError::Parse {
        origin: origin.to_string(),
        message: format!("{place}{message} (merged with its base)"),
    })
}

/// A table path that Shoal defines: a header of a preset's file or of its resolved scenario.
fn is_shoal_section(path: &str) -> bool {
    let has = |text: &str| {
        text.lines().any(|l| {
            let l = l.trim();
            l.starts_with('[') && l.trim_matches(|c| c == '[' || c == ']').trim() == path
        })
    };
    SCENARIO_PRESETS
        .iter()
        .chain(VEHICLE_PRESETS)
        .any(|(_, t)| has(t))
        || SCENARIO_PRESETS
            .iter()
            .any(|(_, t)| Scenario::from_toml(t, "preset", None).is_ok_and(|sc| has(&sc.to_toml())))
}

/// A TOML error as the origin, the line and column, the field (when the error is the
/// schema's) and the parser's message with any value or unknown name it quotes left out: an
/// error never echoes the file's contents.
fn parse_error(
    e: &toml::de::Error,
    text: &str,
    origin: &str,
    at: Option<SchemaLocation>,
) -> ScenarioError {
    let at = at.unwrap_or_default();
    let mut message = redact_message(at.message.as_deref().unwrap_or(e.message()).trim_end());
    if let Some(f) = at.field {
        message = format!("field `{f}`: {message}");
    }
    if let Some(span) = e.span() {
        let start = span.start.min(text.len());
        let before = &text.as_bytes()[..start];
        let line = text.get(..start).map_or(0, |t| t.matches('\n').count()) + 1;
        let column = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
        message = format!("line {line}, column {column}: {message}");
    }
    ScenarioError::Parse {
        origin: origin.to_string(),
        message,
    }
}

/// A serde or parser message with the contents it quotes left out (docs/robustness.md: errors
/// never quote a file's contents). serde puts the offending thing last before `, expected …`
/// (`unknown field `x``, `invalid type: integer `5``, `string "…"`): everything from the
/// first quote of that part is dropped; what follows `expected` is Shoal's schema and is kept
/// (the last `, expected ` is serde's, whatever the quoted part contains). `missing field`
/// and `duplicate field` quote a field Shoal defines, which stays. Messages are cut at 300
/// characters.
pub(crate) fn redact_message(message: &str) -> String {
    let (head, tail) = match message.rfind(", expected ") {
        Some(i) => message.split_at(i),
        None => (message, ""),
    };
    let keeps_name = head.starts_with("missing field `") || head.starts_with("duplicate field `");
    // serde_json adds ` at line L column C` after the name.
    let name_end = head.rfind(" at line ").unwrap_or(head.len());
    let head = if keeps_name && head[..name_end].ends_with('`') && head.matches('`').count() == 2 {
        head.to_string()
    } else {
        let cut = head.find(['`', '"', '\'']).unwrap_or(head.len());
        let h = head[..cut].trim_end();
        match h {
            "unknown field" => "an unknown field".to_string(),
            "unknown variant" => "an unknown variant".to_string(),
            _ => h.to_string(),
        }
    };
    let mut out = format!("{head}{tail}");
    if out.chars().count() > 300 {
        out = out.chars().take(300).collect::<String>() + "…";
    }
    out
}

/// Read a scenario or vehicle file: it must be a regular file (devices, FIFOs and folders are
/// refused without opening them) of at most [`limits::MAX_FILE_BYTES`], in UTF-8. Errors name
/// the path and the reason, never the contents.
pub fn read_text_file(path: &Path, what: &str) -> Result<String, ScenarioError> {
    use std::io::Read;
    let shown = path.display();
    let meta = std::fs::metadata(path)
        .map_err(|e| ScenarioError::NotFound(format!("cannot read {what} {shown}: {e}")))?;
    let regular = |m: &std::fs::Metadata| -> Result<(), ScenarioError> {
        if !m.is_file() {
            return Err(ScenarioError::NotFound(format!(
                "cannot read {what} {shown}: not a regular file"
            )));
        }
        if m.len() > limits::MAX_FILE_BYTES {
            return Err(ScenarioError::NotFound(format!(
                "cannot read {what} {shown}: {} bytes, more than the limit of {} bytes",
                m.len(),
                limits::MAX_FILE_BYTES
            )));
        }
        Ok(())
    };
    regular(&meta)?;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(target_os = "linux")]
    {
        // O_NONBLOCK: a FIFO swapped in after the check cannot block the open.
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(0o4000);
    }
    let file = options
        .open(path)
        .map_err(|e| ScenarioError::NotFound(format!("cannot read {what} {shown}: {e}")))?;
    regular(
        &file
            .metadata()
            .map_err(|e| ScenarioError::NotFound(format!("cannot read {what} {shown}: {e}")))?,
    )?;
    let mut bytes = Vec::new();
    file.take(limits::MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| ScenarioError::NotFound(format!("cannot read {what} {shown}: {e}")))?;
    if bytes.len() as u64 > limits::MAX_FILE_BYTES {
        return Err(ScenarioError::NotFound(format!(
            "cannot read {what} {shown}: more than the limit of {} bytes",
            limits::MAX_FILE_BYTES
        )));
    }
    String::from_utf8(bytes).map_err(|e| {
        ScenarioError::NotFound(format!(
            "cannot read {what} {shown}: not UTF-8 text (invalid byte at offset {})",
            e.utf8_error().valid_up_to()
        ))
    })
}

/// The parameters of a vehicle preset.
pub fn vehicle_preset(name: &str) -> Result<VehicleParams, ScenarioError> {
    let Some((_, text)) = VEHICLE_PRESETS.iter().find(|(n, _)| *n == name) else {
        let names: Vec<_> = VEHICLE_PRESETS.iter().map(|(n, _)| *n).collect();
        return Err(ScenarioError::NotFound(format!(
            "unknown vehicle model (its name is left out): not a preset ({}) nor a .toml file",
            names.join(", ")
        )));
    };
    parse_vehicle(text, &format!("vehicle preset {name:?}"), None)
}

/// Parse a vehicle description; `base = "lauv"` (a vehicle preset or file) starts from another
/// vehicle, merged key by key as in scenario files.
fn parse_vehicle(
    text: &str,
    origin: &str,
    base_dir: Option<&Path>,
) -> Result<VehicleParams, ScenarioError> {
    let table: toml::Table = parse(text, origin)?;
    if !table.contains_key("base") {
        return parse(text, origin);
    }
    let merged = resolve_base_in(table, origin, base_dir, 0, VEHICLE_PRESETS)?;
    from_merged(&merged, origin)
}

fn default_physics_dt() -> f64 {
    0.01
}
fn default_control_dt() -> f64 {
    0.1
}
fn default_duration() -> f64 {
    60.0
}
fn default_ws_min() -> [f64; 3] {
    [0.0, 0.0, 0.0]
}
fn default_ws_max() -> [f64; 3] {
    [80.0, 80.0, 20.0]
}

/// The `[time]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// Physics (integration) step (s).
    #[serde(default = "default_physics_dt")]
    pub physics_dt: f64,
    /// Control / decision step (s): an integer multiple of physics_dt.
    #[serde(default = "default_control_dt")]
    pub control_dt: f64,
    /// Episode length (s).
    #[serde(default = "default_duration")]
    pub duration: f64,
}

impl Default for TimeConfig {
    fn default() -> Self {
        Self {
            physics_dt: default_physics_dt(),
            control_dt: default_control_dt(),
            duration: default_duration(),
        }
    }
}

/// The `[workspace]` section: an axis-aligned box, z positive down (depth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceConfig {
    #[serde(default = "default_ws_min")]
    pub min: [f64; 3],
    #[serde(default = "default_ws_max")]
    pub max: [f64; 3],
    /// The water surface at z = 0: a vehicle's buoyancy falls with the part of its hull
    /// above it (docs/model.md), so a buoyant vehicle floats instead of rising into the air.
    #[serde(default = "default_true")]
    pub free_surface: bool,
}

fn default_true() -> bool {
    true
}

impl Default for WorkspaceConfig {
    fn default() -> Self {
        Self {
            min: default_ws_min(),
            max: default_ws_max(),
            free_surface: true,
        }
    }
}

/// One `[[vehicles]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    pub name: String,
    /// A vehicle preset name (`lauv`, `remus100`) or a path to a vehicle TOML file (relative to
    /// the scenario file). Exactly one of `model` and `params` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The vehicle inline.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub params: Option<VehicleParams>,
    /// Initial position [x, y, z] (m, z = depth).
    pub position: [f64; 3],
    /// Initial attitude [roll, pitch, yaw] (rad).
    #[serde(default)]
    pub attitude: [f64; 3],
    /// Initial body velocity [u, v, w, p, q, r].
    #[serde(default)]
    pub body_velocity: [f64; 6],
    /// Who flies it: `adaptive_smc` (default when the scenario has a path or a formation),
    /// `adaptive_smc_mpc`, `traditional_smc`, `pid`, or `external` (actions from `step`;
    /// the default otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerKind>,
}

/// The whole scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub time: TimeConfig,
    #[serde(default)]
    pub workspace: WorkspaceConfig,
    pub vehicles: Vec<VehicleSpec>,
    #[serde(default)]
    pub actuation: ActuationConfig,
    #[serde(default)]
    pub flow: FlowConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<DisturbanceConfig>,
    /// The leader's path (the first vehicle is the leader).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathConfig>,
    /// Follower slots (vehicles after the first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub formation: Option<FormationConfig>,
    #[serde(default)]
    pub controller: ControllerConfig,
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// Navigation noise on what the controllers and learned policies see.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensors: Option<crate::sensors::SensorConfig>,
    /// Per-episode randomisation, drawn from each env's seeded stream at reset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub randomize: Option<RandomizeConfig>,
    /// The leader heard over an acoustic link (with `formation.anchor = "acoustic"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acoustic: Option<crate::acoustic::AcousticConfig>,
    /// Underwater navigation: DVL dead reckoning fused with USBL fixes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub navigation: Option<crate::navigation::NavigationConfig>,
}

/// The `[randomize]` section: what changes from episode to episode (drawn at reset from the
/// env's own RNG stream, after the disturbance and current draws).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RandomizeConfig {
    /// Range [lo, hi] of a multiplier of the water velocity (every flow kind):
    /// 0 ≤ lo ≤ hi ≤ [`MAX_MULTIPLIER`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flow_speed: Option<[f64; 2]>,
    /// Range [lo, hi] of a multiplier of the disturbance amplitudes:
    /// 0 ≤ lo ≤ hi ≤ [`MAX_MULTIPLIER`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<[f64; 2]>,
    /// Range [lo, hi] of the controllers' nominal-model error (replaces
    /// `controller.model_error`): −0.9 < lo ≤ hi < 0.9.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_error: Option<[f64; 2]>,
    /// Uniform offset (m, per axis, ±) added to each follower's start position, in
    /// [0, [`MAX_START_SHIFT`]].
    #[serde(default)]
    pub start_offset: f64,
    /// Uniform horizontal shift (m, ±, per axis) of the leader's path, the slots and every
    /// start position, in [0, [`MAX_START_SHIFT`]].
    #[serde(default)]
    pub path_shift: f64,
    /// Per vehicle and episode, separate uniform ± errors of the controllers' nominal mass,
    /// added mass, damping and buoyancy (replaces `controller.model_error`), each in [0, 0.9).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameter_error: Option<ParameterError>,
    /// Each follower starts this far (m, uniform in [lo, hi], 0 ≤ lo ≤ hi ≤
    /// [`MAX_START_SHIFT`]) from its start position, in a random direction (azimuth anywhere,
    /// elevation within ±30°).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_distance: Option<[f64; 2]>,
    /// Each follower's start heading is off by up to this (rad, uniform ±), in [0, π].
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub start_heading: f64,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
}

/// `[randomize.parameter_error]`: the bound of each relative error (uniform ±), in [0, 0.9).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ParameterError {
    #[serde(default)]
    pub mass: f64,
    #[serde(default)]
    pub added_mass: f64,
    #[serde(default)]
    pub damping: f64,
    #[serde(default)]
    pub buoyancy: f64,
}

/// Largest per-episode multiplier of the current or the disturbance: ten times the
/// scenario's is another scenario, not a randomisation of it.
pub const MAX_MULTIPLIER: f64 = 10.0;
/// Largest random start offset, start distance or path shift (m): a kilometre, past any
/// formation's workspace.
pub const MAX_START_SHIFT: f64 = 1000.0;

impl RandomizeConfig {
    pub fn validate(&self) -> Result<(), ScenarioError> {
        for (name, r) in [
            ("flow_speed", self.flow_speed),
            ("disturbance", self.disturbance),
        ] {
            if let Some([lo, hi]) = r {
                if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi >= lo) {
                    return Err(ScenarioError::invalid(
                        format!("randomize.{name}"),
                        format!("must be [lo, hi] with 0 ≤ lo ≤ hi, got [{lo}, {hi}]"),
                    ));
                }
                if hi > MAX_MULTIPLIER {
                    return Err(ScenarioError::invalid(
                        format!("randomize.{name}"),
                        format!("hi must be at most {MAX_MULTIPLIER} (a multiplier), got {hi}"),
                    ));
                }
            }
        }
        if let Some([lo, hi]) = self.model_error {
            if !(lo > -0.9 && hi < 0.9 && hi >= lo) {
                return Err(ScenarioError::invalid(
                    "randomize.model_error",
                    format!("must be [lo, hi] within (−0.9, 0.9), got [{lo}, {hi}]"),
                ));
            }
        }
        if let Some(p) = &self.parameter_error {
            for (name, v) in [
                ("mass", p.mass),
                ("added_mass", p.added_mass),
                ("damping", p.damping),
                ("buoyancy", p.buoyancy),
            ] {
                if !(v.is_finite() && (0.0..0.9).contains(&v)) {
                    return Err(ScenarioError::invalid(
                        format!("randomize.parameter_error.{name}"),
                        format!("must lie in [0, 0.9), got {v}"),
                    ));
                }
            }
        }
        if let Some([lo, hi]) = self.start_distance {
            if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi >= lo && hi <= MAX_START_SHIFT)
            {
                return Err(ScenarioError::invalid(
                    "randomize.start_distance",
                    format!(
                        "must be [lo, hi] m with 0 ≤ lo ≤ hi ≤ {MAX_START_SHIFT}, got [{lo}, {hi}]"
                    ),
                ));
            }
        }
        if !(self.start_heading.is_finite()
            && (0.0..=std::f64::consts::PI).contains(&self.start_heading))
        {
            return Err(ScenarioError::invalid(
                "randomize.start_heading",
                format!("must lie in [0, π] rad, got {}", self.start_heading),
            ));
        }
        for (name, v) in [
            ("start_offset", self.start_offset),
            ("path_shift", self.path_shift),
        ] {
            limits::check_range(&format!("randomize.{name}"), v, 0.0, MAX_START_SHIFT, " m")?;
        }
        Ok(())
    }
}

/// A validated scenario, ready to be stepped.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The configuration with every vehicle model resolved inline (self-contained).
    pub config: ScenarioConfig,
    pub models: Vec<VehicleModel>,
    pub flow: Flow,
    pub actuator: Actuator,
    pub disturbance: Option<DisturbanceConfig>,
    /// Physics steps per control step.
    pub substeps: usize,
    pub path: Option<LeaderPath>,
    /// Slot offsets of the followers (vehicles 1..), empty without a formation.
    pub offsets: Vec<[f64; 3]>,
    /// The controller flying each vehicle.
    pub kinds: Vec<ControllerKind>,
    /// The vehicles the expert (the adaptive SMC's memory, shadowing whoever flies) follows
    /// besides those the adaptive SMC flies itself: asked for by who reads it (`World`'s
    /// `follow_expert`, a task's expert action, residual base or controller-state block).
    pub expert: Vec<bool>,
    /// The controllers' nominal model of each vehicle.
    pub nominal: Vec<VehicleModel>,
    pub controllers: ControllerSet,
}

impl Scenario {
    /// Load a scenario by the one rule of every entry point: a preset's name is that preset;
    /// anything else is a path to a TOML file (write `./paper` for a file named like a preset).
    pub fn load(spec: &str) -> Result<Self, ScenarioError> {
        if let Some((name, text)) = SCENARIO_PRESETS.iter().find(|(n, _)| *n == spec) {
            return Self::from_toml(text, &format!("preset {name:?}"), None);
        }
        let path = Path::new(spec);
        if !path.exists() && !looks_like_path(spec) {
            let names: Vec<_> = SCENARIO_PRESETS.iter().map(|(n, _)| *n).collect();
            return Err(ScenarioError::NotFound(format!(
                "unknown scenario {spec:?}: not a preset ({}) nor an existing file",
                names.join(", ")
            )));
        }
        Self::load_file(path)
    }

    /// Load a scenario file (never a preset); relative paths inside it resolve against its
    /// folder.
    pub fn load_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = read_text_file(path, "scenario file")?;
        let dir = absolute_parent(path);
        Self::from_toml(&text, &path.display().to_string(), dir.as_deref())
    }

    /// Parse and validate TOML text. `base_dir` resolves relative vehicle model paths and
    /// a relative `base`.
    ///
    /// A file may start from another scenario with `base = "paper"` (a preset name or a path):
    /// its tables are merged key by key over the base's (a table whose `kind`/`mode` differs
    /// replaces the base's table; arrays, `[[vehicles]]` included, replace the base's).
    pub fn from_toml(
        text: &str,
        origin: &str,
        base_dir: Option<&Path>,
    ) -> Result<Self, ScenarioError> {
        let table: toml::Table = parse(text, origin)?;
        if !table.contains_key("base") {
            let config: ScenarioConfig = parse(text, origin)?;
            return Self::from_config(config, base_dir);
        }
        let merged = resolve_base(table, origin, base_dir, 0)?;
        let config: ScenarioConfig = from_merged(&merged, origin)?;
        Self::from_config(config, base_dir)
    }

    /// Validate and compile a configuration: a table of contents of named steps, in the
    /// order their errors are reported (the first wrong thing found is the one named).
    pub fn from_config(
        mut config: ScenarioConfig,
        base_dir: Option<&Path>,
    ) -> Result<Self, ScenarioError> {
        limits::check_serialised(&config, "")?;
        let substeps = check_time(&config.time)?;
        check_workspace(&config.workspace)?;
        let models = compile_vehicles(&mut config, base_dir)?;
        let flow = compile_flow(&mut config, base_dir)?;
        let actuator = compile_actuation(&config.actuation, &models)?;
        check_sections(&mut config)?;
        check_acoustic_link(&config)?;
        let path = compile_path(&config)?;
        let offsets = compile_formation(&config)?;
        let kinds = controller_kinds(&config, path.is_some());
        let nominal = nominal_models(&config.controller, &models)?;
        let controllers = ControllerSet::new(&config.controller);
        Ok(Self {
            disturbance: config.disturbance.clone(),
            config,
            models,
            flow,
            actuator,
            substeps,
            path,
            offsets,
            expert: vec![false; kinds.len()],
            kinds,
            nominal,
            controllers,
        })
    }

    /// Set the controller of vehicle `v` (the configuration follows, so `to_toml` keeps it).
    pub fn set_controller(&mut self, v: usize, kind: ControllerKind) {
        self.kinds[v] = kind;
        self.config.vehicles[v].controller = Some(kind);
    }

    /// Whether the expert's memory advances for vehicle `v`: the adaptive SMC flies it, or
    /// someone asked to read its expert.
    pub fn follows_expert(&self, v: usize) -> bool {
        self.kinds[v] == ControllerKind::AdaptiveSmc || self.expert[v]
    }

    /// Self-contained TOML of this scenario (vehicle models inline).
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.config).expect("a validated scenario serialises")
    }

    /// The scenario's configuration as a TOML tree (vehicle models inline, defaults filled).
    pub fn to_table(&self) -> toml::Table {
        toml::Table::try_from(&self.config).expect("a validated scenario serialises")
    }

    /// The top-level sections the scenario has, in [`SECTIONS`]' order: the defaulted ones
    /// always (`time`, `workspace`, …), an optional one (`acoustic`, `randomize`, …) when given.
    pub fn sections(&self) -> Vec<&'static str> {
        let table = self.to_table();
        SECTIONS
            .iter()
            .copied()
            .filter(|s| table.contains_key(*s))
            .collect()
    }

    /// Another scenario from this one: the sections named in `drop` removed whole (a
    /// defaulted section then takes its defaults), then `overrides` merged over the rest by
    /// the rule of `base =` (tables key by key, a table whose `kind`/`mode` tag differs
    /// replaced whole, arrays replaced), then validated and compiled like a file. Relative
    /// paths in `overrides` (a gridded flow's files) resolve against `base_dir`.
    pub fn derive(
        &self,
        overrides: toml::Table,
        drop: &[String],
        base_dir: Option<&Path>,
    ) -> Result<Self, ScenarioError> {
        let mut table = self.to_table();
        for name in drop {
            if !SECTIONS.contains(&name.as_str()) {
                return Err(ScenarioError::invalid(
                    "drop",
                    format!(
                        "{name:?} is not a section a scenario can drop ({})",
                        SECTIONS.join(", ")
                    ),
                ));
            }
            table.remove(name.as_str());
        }
        if overrides.contains_key("base") {
            return Err(ScenarioError::invalid(
                "base",
                "a derived scenario's base is the scenario it is derived from",
            ));
        }
        let origin = format!("derived from {:?}", self.config.name);
        let config: ScenarioConfig = from_merged(&merge(table, overrides), &origin)?;
        Self::from_config(config, base_dir)
    }

    pub fn num_vehicles(&self) -> usize {
        self.models.len()
    }

    pub fn physics_dt(&self) -> f64 {
        self.config.time.physics_dt
    }

    pub fn control_dt(&self) -> f64 {
        self.config.time.control_dt
    }
}

/// A preset's `[time]`, its bases resolved, without compiling it (no vehicle, flow or field
/// file is loaded): what the Python registry reads for an env's episode length.
pub fn preset_time(name: &str) -> Result<TimeConfig, ScenarioError> {
    let Some((_, text)) = SCENARIO_PRESETS.iter().find(|(n, _)| *n == name) else {
        return Err(ScenarioError::NotFound(format!(
            "no scenario preset named {name:?}"
        )));
    };
    let origin = format!("preset {name:?}");
    let merged = resolve_base(parse(text, &origin)?, &origin, None, 0)?;
    match merged.get("time") {
        Some(t) => from_merged(t.as_table().unwrap_or(&toml::Table::new()), &origin),
        None => Ok(TimeConfig::default()),
    }
}

// ---------------------------------------------------------------- the steps of `from_config`

/// `[time]`: positive, finite steps within the limits; control_dt an integer multiple of
/// physics_dt. Returns the physics steps per control step.
fn check_time(t: &TimeConfig) -> Result<usize, ScenarioError> {
    for (name, v) in [
        ("time.physics_dt", t.physics_dt),
        ("time.control_dt", t.control_dt),
        ("time.duration", t.duration),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(ScenarioError::invalid(
                name,
                format!("must be finite and > 0 s, got {v}"),
            ));
        }
    }
    if t.physics_dt < limits::MIN_PHYSICS_DT {
        return Err(ScenarioError::invalid(
            "time.physics_dt",
            format!(
                "must be ≥ {} s, got {}",
                limits::MIN_PHYSICS_DT,
                t.physics_dt
            ),
        ));
    }
    let ratio = t.control_dt / t.physics_dt;
    if ratio > limits::MAX_SUBSTEPS as f64 + 0.5 {
        return Err(ScenarioError::invalid(
            "time.control_dt",
            format!(
                "control_dt / physics_dt is more than the limit of {} physics steps per \
                 control step",
                limits::MAX_SUBSTEPS
            ),
        ));
    }
    if t.duration / t.physics_dt > limits::MAX_EPISODE_STEPS {
        return Err(ScenarioError::invalid(
            "time.duration",
            format!(
                "duration / physics_dt is more than the limit of {:e} physics steps in an \
                 episode",
                limits::MAX_EPISODE_STEPS
            ),
        ));
    }
    let substeps = ratio.round();
    if substeps < 1.0 || (ratio - substeps).abs() > 1e-9 * ratio.max(1.0) {
        return Err(ScenarioError::invalid(
            "time.control_dt",
            "must be an integer multiple of time.physics_dt",
        ));
    }
    Ok(substeps as usize)
}

/// `[workspace]`: a finite box, min < max on each axis.
fn check_workspace(ws: &WorkspaceConfig) -> Result<(), ScenarioError> {
    for i in 0..3 {
        if !(ws.min[i].is_finite() && ws.max[i].is_finite() && ws.min[i] < ws.max[i]) {
            return Err(ScenarioError::invalid(
                "workspace",
                format!(
                    "min[{i}] must be < max[{i}] (both finite), got {} and {}",
                    ws.min[i], ws.max[i]
                ),
            ));
        }
    }
    Ok(())
}

/// `[[vehicles]]`: one to the limit, each named, its model resolved inline (a preset, a file
/// or `params`), its start finite and inside the workspace, the names unique.
fn compile_vehicles(
    config: &mut ScenarioConfig,
    base_dir: Option<&Path>,
) -> Result<Vec<VehicleModel>, ScenarioError> {
    if config.vehicles.is_empty() {
        return Err(ScenarioError::invalid(
            "vehicles",
            "at least one [[vehicles]] entry is needed",
        ));
    }
    if config.vehicles.len() > limits::MAX_VEHICLES {
        return Err(ScenarioError::invalid(
            "vehicles",
            format!(
                "{} vehicles, more than the limit of {}",
                config.vehicles.len(),
                limits::MAX_VEHICLES
            ),
        ));
    }
    let (lo, hi) = (config.workspace.min, config.workspace.max);
    let mut models = Vec::with_capacity(config.vehicles.len());
    for (i, v) in config.vehicles.iter_mut().enumerate() {
        let field = format!("vehicles[{i}]");
        if v.name.is_empty() {
            return Err(ScenarioError::invalid(
                format!("{field}.name"),
                "must not be empty",
            ));
        }
        let params = match (v.model.take(), v.params.take()) {
            (Some(_), Some(_)) => {
                return Err(ScenarioError::invalid(
                    field,
                    "give either `model` or `params`, not both",
                ));
            }
            (None, None) => {
                return Err(ScenarioError::invalid(
                    format!("{field}.model"),
                    "missing: name a preset (lauv, remus100), a vehicle file, or give `params`",
                ));
            }
            (None, Some(p)) => p,
            (Some(m), None) => {
                let p = resolve_model(&m, base_dir).map_err(|e| match e {
                    ScenarioError::NotFound(msg) => {
                        ScenarioError::invalid(format!("{field}.model"), msg)
                    }
                    other => other,
                })?;
                limits::check_serialised(&p, &format!("{field}.params"))?;
                p
            }
        };
        models.push(VehicleModel::new(
            params.clone(),
            &format!("{field}.params"),
        )?);
        v.params = Some(params);
        for (name, vals) in [
            ("position", &v.position[..]),
            ("attitude", &v.attitude[..]),
            ("body_velocity", &v.body_velocity[..]),
        ] {
            if let Some(x) = vals.iter().find(|x| !x.is_finite()) {
                return Err(ScenarioError::invalid(
                    format!("{field}.{name}"),
                    format!("must be finite, got {x}"),
                ));
            }
        }
        if (0..3).any(|k| v.position[k] < lo[k] || v.position[k] > hi[k]) {
            return Err(ScenarioError::invalid(
                format!("{field}.position"),
                format!(
                    "{:?} is outside the workspace {:?}–{:?}",
                    v.position, lo, hi
                ),
            ));
        }
        for k in 0..6 {
            let (bound, unit) = if k < 3 {
                (limits::MAX_SPEED, " m/s")
            } else {
                (limits::MAX_RATE, " rad/s")
            };
            limits::check_range(
                &format!("{field}.body_velocity[{k}]"),
                v.body_velocity[k],
                -bound,
                bound,
                unit,
            )?;
        }
        if v.attitude[1].abs() >= 89.9f64.to_radians() {
            return Err(ScenarioError::invalid(
                format!("{field}.attitude"),
                "pitch must be within ±89.9° (Euler angles are singular at ±90°)",
            ));
        }
    }
    for i in 0..config.vehicles.len() {
        for j in 0..i {
            if config.vehicles[i].name == config.vehicles[j].name {
                return Err(ScenarioError::invalid(
                    format!("vehicles[{i}].name"),
                    format!("the same name as vehicles[{j}]"),
                ));
            }
        }
    }
    Ok(models)
}

/// `[flow]`: compiled over the workspace; a gridded flow's fields loaded for the episode.
fn compile_flow(
    config: &mut ScenarioConfig,
    base_dir: Option<&Path>,
) -> Result<Flow, ScenarioError> {
    let (lo, hi) = (config.workspace.min, config.workspace.max);
    let fields = match &mut config.flow {
        crate::flow::FlowConfig::Gridded(g) => Some(crate::grid::load(
            g,
            base_dir,
            lo,
            hi,
            config.time.duration,
        )?),
        _ => None,
    };
    let flow = Flow::with_fields(&config.flow, lo, hi, fields)?;
    Ok(flow)
}

/// `[actuation]`: the actuator; with fins, every vehicle has the fins it deflects.
fn compile_actuation(
    actuation: &ActuationConfig,
    models: &[VehicleModel],
) -> Result<Actuator, ScenarioError> {
    let actuator = Actuator::new(actuation)?;
    if actuator.has_fins() {
        if let Some((i, m)) = models
            .iter()
            .enumerate()
            .find(|(_, m)| m.params.fins.len() != crate::actuation::FINS)
        {
            return Err(ScenarioError::invalid(
                format!("vehicles[{i}]"),
                format!(
                    "actuation mode \"propeller_fins\" deflects {} tail fins; this vehicle \
                     has {} ([[fins]])",
                    crate::actuation::FINS,
                    m.params.fins.len()
                ),
            ));
        }
    }
    Ok(actuator)
}

/// The sections validated on their own: disturbance, controller, metrics, randomize, sensors
/// (not beside navigation's noise), navigation (its defaults resolved first).
fn check_sections(config: &mut ScenarioConfig) -> Result<(), ScenarioError> {
    if let Some(d) = &config.disturbance {
        d.validate(config.time.physics_dt)?;
    }
    config.controller.validate()?;
    config.metrics.validate()?;
    if let Some(r) = &config.randomize {
        r.validate()?;
    }
    if let Some(s) = &config.sensors {
        s.validate()?;
        if config.navigation.is_some() && (s.position_noise > 0.0 || s.velocity_noise > 0.0) {
            return Err(ScenarioError::invalid(
                "sensors.position_noise",
                "with [navigation] the position and velocity come from the navigation \
                 filter: give their noise there (dvl_noise, fix_noise), not in [sensors]",
            ));
        }
    }
    if let Some(n) = &mut config.navigation {
        n.resolve();
        n.validate()?;
    }
    Ok(())
}

/// `[acoustic]` and `anchor = "acoustic"` go together.
fn check_acoustic_link(config: &ScenarioConfig) -> Result<(), ScenarioError> {
    let acoustic_anchor = config
        .formation
        .as_ref()
        .is_some_and(|f| f.anchor == crate::formation::Anchor::Acoustic);
    match (&config.acoustic, acoustic_anchor) {
        (Some(a), true) => a.validate(config.time.control_dt)?,
        (Some(_), false) => {
            return Err(ScenarioError::invalid(
                "acoustic",
                "the acoustic link carries the leader to the followers: it needs a \
                 [formation] with anchor = \"acoustic\"",
            ));
        }
        (None, true) => {
            return Err(ScenarioError::invalid(
                "formation.anchor",
                "anchor = \"acoustic\" needs an [acoustic] section (its period, delays \
                 and loss)",
            ));
        }
        (None, false) => {}
    }
    Ok(())
}

/// `[path]`: the leader's path, finite over the whole episode.
fn compile_path(config: &ScenarioConfig) -> Result<Option<LeaderPath>, ScenarioError> {
    let path = config.path.as_ref().map(LeaderPath::new).transpose()?;
    if let Some(p) = &path {
        check_path_over_episode(p, config.time.duration)?;
    }
    Ok(path)
}

/// `[formation]`: the followers' slot offsets (none without a formation), its broadcast
/// delay within the limit.
fn compile_formation(config: &ScenarioConfig) -> Result<Vec<[f64; 3]>, ScenarioError> {
    let n_followers = config.vehicles.len() - 1;
    let offsets = match &config.formation {
        Some(f) => {
            if f.comm_delay / config.time.control_dt > limits::MAX_DELAY_STEPS as f64 {
                return Err(ScenarioError::invalid(
                    "formation.comm_delay",
                    format!(
                        "{} s is more than {} control steps",
                        f.comm_delay,
                        limits::MAX_DELAY_STEPS
                    ),
                ));
            }
            f.offsets(n_followers)?
        }
        None => Vec::new(),
    };
    Ok(offsets)
}

/// The controller of each vehicle: its own, else the adaptive SMC when the scenario guides
/// (a path or a formation), else `external`.
fn controller_kinds(config: &ScenarioConfig, has_path: bool) -> Vec<ControllerKind> {
    let guided = has_path || config.formation.is_some();
    let default_kind = if guided {
        ControllerKind::AdaptiveSmc
    } else {
        ControllerKind::External
    };
    config
        .vehicles
        .iter()
        .map(|v| v.controller.unwrap_or(default_kind))
        .collect()
}

/// The controllers' nominal model of each vehicle (`[controller] model_error`).
fn nominal_models(
    controller: &ControllerConfig,
    models: &[VehicleModel],
) -> Result<Vec<VehicleModel>, ScenarioError> {
    models
        .iter()
        .enumerate()
        .map(|(i, m)| {
            VehicleModel::new(
                controller.nominal_params(&m.params),
                &format!("vehicles[{i}] (nominal model)"),
            )
        })
        .collect()
}

/// The leader's desired motion, sampled over the episode, stays finite and within the
/// magnitude limits (a path can be valid in its parameters and still run away, e.g. a sampled
/// curve whose times are a nanosecond apart).
fn check_path_over_episode(path: &LeaderPath, duration: f64) -> Result<(), ScenarioError> {
    const SAMPLES: usize = 4096;
    let big = 10.0 * limits::MAX_MAGNITUDE;
    for i in 0..=SAMPLES {
        let t = duration * i as f64 / SAMPLES as f64;
        let q = path.at(t);
        let values = q.position.iter().chain(&q.velocity).chain(&q.acceleration);
        if values.clone().any(|v| !v.is_finite() || v.abs() > big) {
            return Err(ScenarioError::invalid(
                "path",
                format!(
                    "the desired motion at t = {t} s is not finite or beyond ±{big:e} \
                     (position {:?}, velocity {:?})",
                    q.position, q.velocity
                ),
            ));
        }
    }
    Ok(())
}

fn resolve_base(
    table: toml::Table,
    origin: &str,
    base_dir: Option<&Path>,
    depth: usize,
) -> Result<toml::Table, ScenarioError> {
    resolve_base_in(table, origin, base_dir, depth, SCENARIO_PRESETS)
}

/// Resolve `base = "…"` (a preset of `presets` or a file) and merge the table over it.
fn resolve_base_in(
    mut table: toml::Table,
    origin: &str,
    base_dir: Option<&Path>,
    depth: usize,
    presets: &[(&str, &str)],
) -> Result<toml::Table, ScenarioError> {
    let Some(base) = table.remove("base") else {
        return Ok(table);
    };
    let Some(name) = base.as_str() else {
        return Err(ScenarioError::invalid(
            "base",
            "must be a preset name or a file path",
        ));
    };
    if depth > 8 {
        return Err(ScenarioError::invalid(
            "base",
            "more than 8 levels of `base` (a cycle?)",
        ));
    }
    let (text, dir): (String, Option<PathBuf>) =
        if let Some((_, t)) = presets.iter().find(|(n, _)| *n == name) {
            ((*t).to_string(), None)
        } else {
            let path = resolve_path(name, base_dir, &format!("{origin}: base"))?;
            let text = read_text_file(&path, "base file")?;
            (text, absolute_parent(&path))
        };
    let shown = if dir.is_some() {
        name.to_string()
    } else {
        format!("preset {name:?}")
    };
    let mut parent: toml::Table = parse(&text, &shown)?;
    // The base's own relative vehicle files resolve against the base's folder.
    if let (Some(d), Some(toml::Value::Array(vs))) = (&dir, parent.get_mut("vehicles")) {
        for v in vs.iter_mut() {
            if let Some(toml::Value::String(m)) = v.get_mut("model") {
                // A name that is not a path is a preset's name (the one rule), left as it is.
                if looks_like_path(m)
                    && !is_preset(m, VEHICLE_PRESETS)
                    && Path::new(m.as_str()).is_relative()
                {
                    *m = d.join(m.as_str()).display().to_string();
                }
            }
        }
    }
    // So do its gridded flow's field files (a name not found there falls back to Shoal's
    // data folder, as in the file itself).
    if let (Some(d), Some(toml::Value::Table(flow))) = (&dir, parent.get_mut("flow")) {
        crate::grid::absolutize(flow, d);
    }
    let parent = resolve_base_in(parent, &shown, dir.as_deref(), depth + 1, presets)?;
    Ok(merge(parent, table))
}

/// A name that is clearly a path: it has a folder separator or a `.toml` extension.
fn looks_like_path(name: &str) -> bool {
    name.contains(['/', '\\'])
        || Path::new(name)
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
}

fn is_preset(name: &str, presets: &[(&str, &str)]) -> bool {
    presets.iter().any(|(n, _)| *n == name)
}

/// The folder of a file, absolute (relative paths inside the file resolve against it).
fn absolute_parent(path: &Path) -> Option<PathBuf> {
    let abs = std::path::absolute(path).ok()?;
    abs.parent().map(Path::to_path_buf)
}

/// A path named in a file or text: absolute as given, relative against `base_dir` (the
/// including file's folder); relative without one is an error (TOML text has no folder).
fn resolve_path(name: &str, base_dir: Option<&Path>, what: &str) -> Result<PathBuf, ScenarioError> {
    let p = Path::new(name);
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    match base_dir {
        Some(d) => Ok(d.join(p)),
        None => Err(ScenarioError::NotFound(format!(
            "{what} {name:?} is not a preset, and a relative path needs a folder to resolve \
             against: load the text from a file, pass base_dir, or give an absolute path"
        ))),
    }
}

/// Merge `over` into `base`: tables key by key, everything else replaced. A table whose
/// `kind` or `mode` tag differs from the base's replaces it whole.
fn merge(mut base: toml::Table, over: toml::Table) -> toml::Table {
    for (k, v) in over {
        match (base.remove(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                let retagged = ["kind", "mode"]
                    .iter()
                    .any(|tag| o.get(*tag).is_some_and(|t| b.get(*tag) != Some(t)));
                let m = if retagged { o } else { merge(b, o) };
                base.insert(k, toml::Value::Table(m));
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
    base
}

fn resolve_model(model: &str, base_dir: Option<&Path>) -> Result<VehicleParams, ScenarioError> {
    if is_preset(model, VEHICLE_PRESETS) {
        return vehicle_preset(model);
    }
    if !looks_like_path(model) {
        // Not a path (no folder, no .toml): an unknown preset; the error lists the presets.
        return vehicle_preset(model);
    }
    let path = resolve_path(model, base_dir, "vehicle model")?;
    let text = read_text_file(&path, "vehicle file")?;
    parse_vehicle(
        &text,
        &path.display().to_string(),
        absolute_parent(&path).as_deref(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derive_drops_whole_sections_and_merges_like_base() {
        let ocean = Scenario::load("ocean_v3").unwrap();
        // Nothing asked: the same scenario, to the byte.
        let same = ocean.derive(toml::Table::new(), &[], None).unwrap();
        assert_eq!(same.to_toml(), ocean.to_toml());
        assert!(ocean.sections().contains(&"navigation"));
        // Dropped, then merged: the same as a file written that way over the resolved text.
        let drop = vec!["navigation".to_string(), "acoustic".to_string()];
        let link: toml::Table = toml::from_str("[acoustic]\nperiod = 0.1\nloss = 0.0\n").unwrap();
        let derived = ocean.derive(link, &drop, None).unwrap();
        assert!(!derived.sections().contains(&"navigation"));
        let mut by_hand = ocean.to_table();
        by_hand.remove("navigation");
        by_hand.insert(
            "acoustic".into(),
            toml::from_str::<toml::Table>("period = 0.1\nloss = 0.0\n")
                .unwrap()
                .into(),
        );
        let text = toml::to_string(&by_hand).unwrap();
        assert_eq!(
            derived.to_toml(),
            Scenario::from_toml(&text, "t", None).unwrap().to_toml()
        );
        // A table retagged replaces the base's whole; keys of the same tag merge.
        let still: toml::Table = toml::from_str("[flow]\nkind = \"none\"\n").unwrap();
        let paper = Scenario::load("paper").unwrap();
        let derived = paper.derive(still, &[], None).unwrap();
        assert_eq!(derived.config.flow, FlowConfig::None);
        let shorter: toml::Table = toml::from_str("[time]\nduration = 5.0\n").unwrap();
        let derived = paper.derive(shorter, &[], None).unwrap();
        assert_eq!(derived.config.time.duration, 5.0);
        assert_eq!(derived.config.time.control_dt, paper.config.time.control_dt);
        // Refused, naming what is wrong.
        let e = paper
            .derive(toml::Table::new(), &["vehicles".into()], None)
            .unwrap_err();
        assert!(
            e.to_string().contains("\"vehicles\" is not a section"),
            "{e}"
        );
        let base: toml::Table = toml::from_str("base = \"ocean\"\n").unwrap();
        let e = paper.derive(base, &[], None).unwrap_err();
        assert!(e.to_string().contains("base"), "{e}");
        let bad: toml::Table = toml::from_str("[time]\ncontrol_dt = -1.0\n").unwrap();
        let e = paper.derive(bad, &[], None).unwrap_err();
        assert!(e.to_string().contains("time.control_dt"), "{e}");
    }

    #[test]
    fn preset_time_is_the_compiled_scenarios() {
        for (name, _) in SCENARIO_PRESETS {
            let time = preset_time(name).unwrap();
            if let Ok(sc) = Scenario::load(name) {
                assert_eq!(time, sc.config.time, "{name}");
            }
        }
        assert!(preset_time("nosuch").is_err());
    }

    #[test]
    fn presets_load() {
        // The gridded presets need a field reader: rust/core/tests/grid.rs registers one and
        // loads `gridded`; the Python tests load all three.
        let gridded = ["gridded", "ocean_gridded", "ocean_gridded_test"];
        for (name, _) in SCENARIO_PRESETS
            .iter()
            .filter(|(n, _)| !gridded.contains(n))
        {
            Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        for name in gridded {
            let e = Scenario::load(name).unwrap_err().to_string();
            assert!(e.contains("needs a field reader"), "{e}");
        }
        for (name, _) in VEHICLE_PRESETS {
            VehicleModel::new(vehicle_preset(name).unwrap(), name).unwrap();
        }
    }

    #[test]
    fn round_trips_through_toml() {
        let s = Scenario::load("paper").unwrap();
        let again = Scenario::from_toml(&s.to_toml(), "round trip", None).unwrap();
        assert_eq!(s.config, again.config);
    }

    fn paper_with(edit: impl Fn(&mut ScenarioConfig)) -> Result<Scenario, ScenarioError> {
        let mut cfg = Scenario::load("paper").unwrap().config;
        edit(&mut cfg);
        Scenario::from_config(cfg, None)
    }

    #[test]
    fn messages_name_the_field() {
        type Edit = Box<dyn Fn(&mut ScenarioConfig)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|c| c.time.physics_dt = 0.0), "time.physics_dt"),
            (Box::new(|c| c.time.physics_dt = -0.01), "time.physics_dt"),
            (Box::new(|c| c.time.control_dt = 0.015), "time.control_dt"),
            (
                Box::new(|c| c.vehicles[1].position = [90.0, 10.0, 5.0]),
                "vehicles[1].position",
            ),
            (
                Box::new(|c| c.vehicles[0].params.as_mut().unwrap().mass = -1.0),
                "vehicles[0].params.mass",
            ),
            (
                Box::new(|c| c.vehicles[2].params.as_mut().unwrap().added_mass[1] = -100.0),
                "not positive definite",
            ),
            (
                Box::new(|c| {
                    if let FlowConfig::MeanderingJet(j) = &mut c.flow {
                        j.layer_divisors[2] = -4.0;
                    }
                }),
                "flow.layer_divisors[2]",
            ),
            (Box::new(|c| c.vehicles.clear()), "vehicles"),
        ];
        for (edit, needle) in cases {
            let err = paper_with(edit).unwrap_err().to_string();
            assert!(err.contains(needle), "{needle:?} not in {err:?}");
        }
    }

    #[test]
    fn unknown_fields_are_errors() {
        let text = Scenario::load("paper").unwrap().to_toml() + "\n[extra]\nfoo = 1\n";
        let err = Scenario::from_toml(&text, "typo", None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field"), "{err}");
        let text = Scenario::load("paper")
            .unwrap()
            .to_toml()
            .replace("peak_speed", "peak_sped");
        let err = Scenario::from_toml(&text, "typo", None)
            .unwrap_err()
            .to_string();
        // The unknown name is not echoed; Shoal's own field names are listed.
        assert!(!err.contains("peak_sped"), "{err}");
        assert!(
            err.contains("an unknown field") && err.contains("`peak_speed`"),
            "{err}"
        );
    }

    #[test]
    fn base_merges_tables_and_retags() {
        let text = r#"
base = "paper"
name = "variant"
[flow]
peak_speed = 0.3
[actuation]
mode = "thrusters"
k1 = 0.9
k2 = 0.9
k3 = 1.0
l1 = 0.9
l2 = 0.9
t1 = 0.2
t2 = 0.2
t3 = 0.3
t4 = 0.3
r1 = 0.1
r2 = 0.1
r3 = 0.5
max_thrust = 40.0
"#;
        let s = Scenario::from_toml(text, "variant", None).unwrap();
        let paper = Scenario::load("paper").unwrap();
        assert_eq!(s.config.name, "variant");
        assert_eq!(s.config.vehicles, paper.config.vehicles);
        match (&s.config.flow, &paper.config.flow) {
            (FlowConfig::MeanderingJet(a), FlowConfig::MeanderingJet(b)) => {
                assert_eq!(a.peak_speed, 0.3);
                assert_eq!(a.layer_divisors, b.layer_divisors);
            }
            _ => panic!("flow kind changed"),
        }
        assert_eq!(s.actuator.action_dim(), 3);
        let err = Scenario::from_toml("base = \"paper\"\n[flow]\npeak_sped = 1.0\n", "t", None)
            .unwrap_err()
            .to_string();
        assert!(!err.contains("peak_sped"), "{err}");
        assert!(err.contains("in [flow]: an unknown field"), "{err}");
    }

    #[test]
    fn type_errors_name_the_field() {
        for (text, needle) in [
            (
                "[acoustic]\nperiod = \"x\"\n",
                "in [acoustic], field `acoustic.period`",
            ),
            (
                "[acoustic]\nperiod = { a = 1 }\n",
                "field `acoustic.period`",
            ),
            (
                "[actuation]\nfin_rate = true\n",
                "field `actuation.fin_rate`",
            ),
            ("[actuation]\nmode = 3\n", "field `actuation.mode`"),
            (
                "[disturbance]\nbound = [1.0, 2.0]\n",
                "field `disturbance.bound`",
            ),
            (
                "[disturbance]\ncomponents = -1\n",
                "field `disturbance.components`",
            ),
            (
                "[actuation]\nmode = \"wrench\"\nwrench_limit = [1.0, 1.0, \"x\", 1.0, 1.0, 1.0]\n",
                "field `actuation.wrench_limit[2]`",
            ),
        ] {
            let text = format!("base = \"ocean\"\n{text}");
            let e = Scenario::from_toml(&text, "t", None)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{needle:?} not in {e:?}");
            assert!(!e.contains('"') && !e.contains('\n'), "{e:?}");
        }
        // Without a base: the same field, after the line and column.
        let text = Scenario::load("ocean")
            .unwrap()
            .to_toml()
            .replace("fin_rate = 1.5", "fin_rate = \"fast\"");
        let e = Scenario::from_toml(&text, "t", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("field `actuation.fin_rate`: invalid type"),
            "{e}"
        );
        assert!(e.contains("line "), "{e}");
        // The path gives the index of an array's entry.
        let text = Scenario::load("ocean")
            .unwrap()
            .to_toml()
            .replace("lift_constant = ", "lift_constant = \"x\" # ");
        let e = Scenario::from_toml(&text, "t", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("field `vehicles[0].params.fins[0].lift_constant`"),
            "{e}"
        );
    }

    #[test]
    fn unknown_preset_lists_the_presets() {
        let err = Scenario::load("no-such-thing").unwrap_err().to_string();
        assert!(err.contains("paper"), "{err}");
    }
}
