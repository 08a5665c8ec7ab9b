//! From TOML text and `--set key=value` items to a checked [`Config`]: parse,
//! apply the overrides in order, hand each group its keys (refusing keys of a
//! group that does not apply to the chosen env and algo), validate, and blame
//! every bad value on where it came from, in one line.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::envs::EnvId;

use super::{
    Algo, CommonKeys, Config, DqnKeys, EvalKeys, ExplorationKeys, LogKeys, PixelKeys, PqnKeys, RainbowKeys,
    TabularKeys, rainbow,
};

/// A config that could not be read or is out of range. The message is one line.
#[derive(Debug, thiserror::Error)]
#[error("{source_name}: {message}")]
pub struct ConfigError {
    /// Where the bad value came from: `config FILE`, `--set k=v`, `built-in default config`.
    pub source_name: String,
    pub message: String,
}

impl ConfigError {
    fn new(source_name: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            source_name: source_name.into(),
            message: message.into(),
        }
    }
}

/// Keys of a group that does not apply to the run: refused, or (in a run
/// folder's `config.toml`, which versions before the groups wrote in full)
/// dropped when they hold their default value.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Inapplicable {
    Refuse,
    DropDefaults,
}

/// One change to a config after its file, applied in order: a flag that
/// stands for a key, its value typed by clap (`--seed 3` is `seed = 3`), or
/// a `--set key=value` item as the user wrote it.
#[derive(Debug, Clone, PartialEq)]
pub enum Override {
    Flag {
        /// The flag as the user reads it: `--seed`.
        flag: &'static str,
        key: &'static str,
        value: toml::Value,
    },
    Set(String),
}

impl Override {
    /// The key it sets (none for a `--set` item without `=`).
    pub fn key(&self) -> Option<&str> {
        match self {
            Override::Flag { key, .. } => Some(key),
            Override::Set(item) => item.split_once('=').map(|(k, _)| k.trim()),
        }
    }

    /// The value it sets, as the loader reads it: a `--set` value is a TOML
    /// value, else a bare string.
    pub fn value(&self) -> Option<toml::Value> {
        match self {
            Override::Flag { value, .. } => Some(value.clone()),
            Override::Set(item) => item.split_once('=').map(|(_, v)| {
                let v = v.trim();
                toml_value(v).unwrap_or_else(|| toml::Value::String(v.to_string()))
            }),
        }
    }

    /// Where a message about its value points: `--seed 3`, `--set k=v`.
    pub fn source_name(&self) -> String {
        match self {
            Override::Flag { flag, value, .. } => match value {
                toml::Value::String(s) => format!("{flag} {s}"),
                toml::Value::Array(items) => {
                    let items: Vec<String> = items.iter().map(ToString::to_string).collect();
                    format!("{flag} {}", items.join(","))
                }
                v => format!("{flag} {v}"),
            },
            Override::Set(item) => format!("--set {}", item.escape_debug()),
        }
    }
}

/// `--set` items as overrides.
pub fn sets(items: &[String]) -> Vec<Override> {
    items.iter().cloned().map(Override::Set).collect()
}

/// Reads `path` (or the built-in default), applies `overrides` (`key=value`)
/// in order, and validates the result.
pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config, ConfigError> {
    load_or(path, super::DEFAULT_TOML, overrides)
}

/// As [`load`], with `default_text` standing in when there is no `path`.
pub fn load_or(path: Option<&Path>, default_text: &str, overrides: &[String]) -> Result<Config, ConfigError> {
    resolve(path, default_text, &sets(overrides))
}

/// As [`load_or`], with typed overrides (a command's flags and `--set`s).
pub fn resolve(
    path: Option<&Path>,
    default_text: &str,
    overrides: &[Override],
) -> Result<Config, ConfigError> {
    load_with(path, default_text, overrides, Inapplicable::Refuse)
}

/// The `config.toml` of a run folder, with `overrides`: as [`load`], except
/// that keys the run does not use are let through when they hold their
/// default value (older versions wrote every key).
pub fn load_run(path: &Path, overrides: &[String]) -> Result<Config, ConfigError> {
    resolve_run(path, &sets(overrides))
}

/// As [`load_run`], with typed overrides.
pub fn resolve_run(path: &Path, overrides: &[Override]) -> Result<Config, ConfigError> {
    load_with(
        Some(path),
        super::DEFAULT_TOML,
        overrides,
        Inapplicable::DropDefaults,
    )
}

fn load_with(
    path: Option<&Path>,
    default_text: &str,
    overrides: &[Override],
    inapplicable: Inapplicable,
) -> Result<Config, ConfigError> {
    let (file, text) = read_source(path, default_text)?;
    let mut table = parse_table(&file, &text)?;
    if let Some(key) = table.keys().find(|k| !known_keys().contains(k)) {
        return Err(ConfigError::new(file, unknown_key(key)));
    }
    // `--algo rainbow` (or `--set algo=rainbow`) over a file of another algo
    // (a run's own config.toml, which lists every extension key) turns the
    // preset on all the same; a key `--set` gives still wins.
    let file_algo = table
        .get("algo")
        .and_then(toml::Value::as_str)
        .map(str::to_string);
    // The file turns noisy nets on itself: its ε, if it gives one, is meant for them.
    let noisy_file = table.get("noisy").and_then(toml::Value::as_bool) == Some(true)
        || (table.get("algo").and_then(toml::Value::as_str) == Some("rainbow")
            && table.get("noisy").and_then(toml::Value::as_bool) != Some(false));
    // The keys a user's file gives (a shipped default's are not the user's).
    let file_keys: Vec<String> = match path {
        Some(_) => table.keys().cloned().collect(),
        None => Vec::new(),
    };
    for item in overrides {
        apply_override(&mut table, item)?;
    }
    if !table.contains_key("solved_threshold")
        && let Some(threshold) = external_threshold(&table)
    {
        table.insert("solved_threshold".into(), toml::Value::Float(threshold));
    }
    let sources = Sources {
        file,
        overrides,
        inapplicable,
    };
    let common: CommonKeys = sources.take(&mut table, Ok(()))?;
    // Env and algo first: whether the other groups apply depends on them.
    common.validate().map_err(|m| sources.blame_message(m))?;
    if RainbowKeys::applies(&common).is_ok() {
        let rainbow_by_override = common.algo == Algo::Rainbow && file_algo.as_deref() != Some("rainbow");
        fill_extension_defaults(&mut table, &common, overrides, noisy_file, rainbow_by_override);
    }
    let config = Config {
        exploration: sources.take(&mut table, Ok(()))?,
        dqn: sources.take(&mut table, DqnKeys::applies(&common))?,
        rainbow: sources.take(&mut table, RainbowKeys::applies(&common))?,
        pqn: sources.take(&mut table, PqnKeys::applies(&common))?,
        tabular: sources.take(&mut table, TabularKeys::applies(&common))?,
        pixels: sources.take(&mut table, PixelKeys::applies(&common))?,
        eval: sources.take(&mut table, Ok(()))?,
        log: sources.take(&mut table, Ok(()))?,
        common,
    };
    config.validate().map_err(|m| sources.blame_message(m))?;
    if inapplicable == Inapplicable::Refuse {
        refuse_unused(&config, &sources, &file_keys, || {
            load_with(path, default_text, &[], Inapplicable::Refuse)
        })?;
    }
    if inapplicable == Inapplicable::Refuse {
        conv_covers_the_frame(&config).map_err(|m| sources.blame_message(m))?;
    }
    Ok(config)
}

/// The name a message blames for the file's values, and the file's text
/// (the built-in `default_text` when there is no `path`).
fn read_source(path: Option<&Path>, default_text: &str) -> Result<(String, String), ConfigError> {
    let file = match path {
        Some(p) => format!("config {}", p.display()),
        None => "built-in default config".to_string(),
    };
    let text = match path {
        Some(p) => std::fs::read_to_string(p)
            .map_err(|e| ConfigError::new(file.clone(), format!("cannot read: {e}")))?,
        None => default_text.to_string(),
    };
    Ok((file, text))
}

/// A conv net on a pixel env must see its frames to the edge, rows and columns.
fn conv_covers_the_frame(config: &Config) -> Result<(), super::Invalid> {
    if PixelKeys::applies(&config.common).is_err() || !config.dqn.network.is_conv() {
        return Ok(());
    }
    let p = &config.pixels;
    let net = config.dqn.network;
    let rows = if p.frame_width == 0 {
        "rows and columns"
    } else {
        "rows"
    };
    super::conv_sees_whole_frame(net, ("frame_size", rows), p.frame_size).and_then(|()| match p.frame_width {
        0 => Ok(()),
        width => super::conv_sees_whole_frame(net, ("frame_width", "columns"), width),
    })
}

/// A key the run does not use (`noisy_sigma` without noisy nets) is refused
/// where a user gave it: by `--set`, or in a file that leaves it unused on
/// its own (`file_alone` loads that file without the overrides). A file's
/// key that only an override made unused (a DDQN file's `loss` under
/// `--algo rainbow`) is let through.
fn refuse_unused(
    config: &Config,
    sources: &Sources,
    file_keys: &[String],
    file_alone: impl FnOnce() -> Result<Config, ConfigError>,
) -> Result<(), ConfigError> {
    let unused = config.unused_keys();
    let refuse = |key: &str, why: &str| {
        Err(ConfigError::new(
            sources.blame(key),
            match why.starts_with("is used only with") {
                true => format!("{key} {why}; remove it or turn that on"),
                false => format!("{key} {why}; remove it"),
            },
        ))
    };
    if let Some((key, why)) = unused.iter().find(|(k, _)| sources.set_of(k).is_some()) {
        return refuse(key, why);
    }
    let Some((key, why)) = unused.iter().find(|(k, _)| file_keys.iter().any(|f| f == k)) else {
        return Ok(());
    };
    let used_in_the_file_alone = !sources.overrides.is_empty()
        && file_alone().is_ok_and(|alone| alone.unused_keys().iter().all(|(k, _)| k != key));
    if used_in_the_file_alone {
        Ok(())
    } else {
        refuse(key, why)
    }
}

/// The values of the DQN extensions that depend on other keys, put in
/// `table` where neither the file nor `--set` gave them:
/// - `algo = "rainbow"`: every component on ([`rainbow::PRESET`]), over
///   the file's own values too when only an override made the run rainbow;
/// - C51's support: a bound not given comes from the returns the env
///   allows at this γ, an agent step summing `action_repeat` env rewards on
///   a pixel env unless `clip_rewards` ([`EnvId::return_range`](crate::envs::EnvId::return_range));
/// - noisy nets on: ε 0 (`start_e` and `end_e`), unless `--set` gives either,
///   or the file is one that turns noisy nets on (`noisy = true` or
///   `algo = "rainbow"`) and sets either (a run folder's `config.toml`).
fn fill_extension_defaults(
    table: &mut toml::Table,
    common: &CommonKeys,
    overrides: &[Override],
    noisy_file: bool,
    rainbow_by_override: bool,
) {
    if common.algo == Algo::Rainbow {
        for (key, value) in rainbow::PRESET {
            let over_the_file = rainbow_by_override && last_set(overrides, key).is_none();
            if (!table.contains_key(*key) || over_the_file)
                && let Some(v) = toml_value(value)
            {
                table.insert(key.to_string(), v);
            }
        }
    }
    // Envs trainer does not know keep C51's own default support. A pixel
    // env's agent step sums `action_repeat` rewards, unless they are clipped.
    let defaults = PixelKeys::default();
    let clipped = table
        .get("clip_rewards")
        .and_then(toml::Value::as_bool)
        .unwrap_or(defaults.clip_rewards);
    let repeat = if common.env.is_pixels() && !clipped {
        table
            .get("action_repeat")
            .and_then(toml::Value::as_integer)
            .and_then(|n| usize::try_from(n).ok())
            .unwrap_or(defaults.action_repeat)
    } else {
        1
    };
    if let Some((lo, hi)) = common.env.return_range(common.gamma, repeat) {
        // Rounded to a millionth: 1/(1 − 0.99) is 99.99999999999991 in f64.
        for (key, bound) in [("v_min", lo), ("v_max", hi)] {
            let bound = (bound * 1e6).round() / 1e6;
            table.entry(key).or_insert(toml::Value::Float(bound));
        }
    }
    if table.get("noisy").and_then(toml::Value::as_bool) == Some(true) {
        let keys = ["start_e", "end_e"];
        let noisy_file = noisy_file && !rainbow_by_override;
        let deliberate = keys
            .iter()
            .any(|key| last_set(overrides, key).is_some() || (noisy_file && table.contains_key(*key)));
        if !deliberate {
            for key in keys {
                table.insert(key.into(), toml::Value::Float(0.0));
            }
        }
    }
}

/// The solved threshold where the config gives none, for an env whose
/// threshold trainer does not ship: Gymnasium's `reward_threshold` (or a
/// registered env's own). An env registered without one, like every
/// MinAtar game, is never solved (`f64::MAX`).
fn external_threshold(table: &toml::Table) -> Option<f64> {
    let id: EnvId = table.get("env")?.as_str()?.parse().ok()?;
    let threshold = match id {
        EnvId::Gym(name) => crate::env::gym::spec(name).ok()?.reward_threshold,
        EnvId::Custom(_) => crate::envs::make(id, 0, Default::default())
            .ok()
            .map(|env| env.reward_threshold()),
        EnvId::MinAtar { .. } => None,
        EnvId::Ours { .. } => return None,
    };
    Some(threshold.filter(|t| t.is_finite()).unwrap_or(f64::MAX))
}

/// Where each key's value came from.
struct Sources<'a> {
    file: String,
    overrides: &'a [Override],
    inapplicable: Inapplicable,
}

impl Sources<'_> {
    /// The last override of `key` (none: the file's value).
    fn set_of(&self, key: &str) -> Option<&Override> {
        last_set(self.overrides, key)
    }

    /// Where a message about `key` (or `key[i]`, `key.field`) points.
    fn blame(&self, key: &str) -> String {
        let key = key.split(['[', '.']).next().unwrap_or(key);
        self.set_of(key)
            .map(Override::source_name)
            .unwrap_or_else(|| self.file.clone())
    }

    /// A validation message (which starts with its key), blamed.
    fn blame_message(&self, invalid: super::Invalid) -> ConfigError {
        let message = invalid.to_string();
        let key = message.split([' ', '[']).next().unwrap_or_default();
        ConfigError::new(self.blame(key), message)
    }

    /// Takes group `G`'s keys out of `table` and reads them into a `G`;
    /// `applies` says whether the group means anything for this run.
    fn take<G: Serialize + DeserializeOwned + Default>(
        &self,
        table: &mut toml::Table,
        applies: Result<(), super::Invalid>,
    ) -> Result<G, ConfigError> {
        let defaults = group_keys(&G::default());
        let mut mine = toml::Table::new();
        for (key, default) in &defaults {
            let Some(value) = table.remove(key) else { continue };
            if let Err(why) = &applies {
                let from_file = self.set_of(key).is_none();
                let stale_default =
                    from_file && self.inapplicable == Inapplicable::DropDefaults && &value == default;
                if stale_default {
                    continue;
                }
                return Err(ConfigError::new(
                    self.blame(key),
                    format!("{key} {why}; remove it or change that"),
                ));
            }
            mine.insert(key.clone(), value);
        }
        serde_path_to_error::deserialize(toml::Value::Table(mine)).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner().to_string();
            let message = inner.lines().next().unwrap_or("invalid value").to_string();
            ConfigError::new(self.blame(&key), format!("{key}: {message}"))
        })
    }
}

/// The last of `overrides` that sets `key`.
pub fn last_set<'a>(overrides: &'a [Override], key: &str) -> Option<&'a Override> {
    overrides.iter().rev().find(|o| o.key() == Some(key))
}

/// A group's keys with their default values.
pub(super) fn group_keys<G: Serialize>(group: &G) -> toml::Table {
    toml::Table::try_from(group).unwrap_or_default()
}

/// Every group's keys with their defaults, in the order of `config.toml`.
fn all_groups() -> [toml::Table; 9] {
    [
        group_keys(&CommonKeys::default()),
        group_keys(&ExplorationKeys::default()),
        group_keys(&DqnKeys::default()),
        group_keys(&RainbowKeys::default()),
        group_keys(&PqnKeys::default()),
        group_keys(&TabularKeys::default()),
        group_keys(&PixelKeys::default()),
        group_keys(&EvalKeys::default()),
        group_keys(&LogKeys::default()),
    ]
}

/// Every key any group knows, in the order of `config.toml`.
fn known_keys() -> Vec<String> {
    all_groups().iter().flat_map(|g| g.keys().cloned()).collect()
}

/// `key`'s value in the built-in default config, as TOML writes it.
fn default_of(key: &str) -> String {
    all_groups()
        .iter()
        .find_map(|g| g.get(key).map(ToString::to_string))
        .unwrap_or_else(|| "unset".to_string())
}

fn unknown_key(key: &str) -> String {
    format!("unknown key '{key}'; allowed: {}", known_keys().join(", "))
}

fn parse_table(source_name: &str, text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| {
        let line = e
            .span()
            .map(|s| format!(" at line {}", text[..s.start].matches('\n').count() + 1))
            .unwrap_or_default();
        ConfigError::new(
            source_name,
            format!("TOML syntax error{line}: {}", e.message().trim()),
        )
    })
}

/// `text` read as one TOML value (`0.5`, `true`, `[64, 64]`, `"adam"`), if it is one.
pub fn toml_value(text: &str) -> Option<toml::Value> {
    format!("v = {text}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
}

/// A flag's typed value, or `key=value`: the value is read as a TOML value
/// (`0.5`, `true`, `[64, 64]`, `"adam"`), and as a bare string when it is
/// not one (`adam`).
fn apply_override(table: &mut toml::Table, item: &Override) -> Result<(), ConfigError> {
    let source_name = item.source_name();
    let item = match item {
        Override::Flag { key, value, .. } => {
            table.insert(key.to_string(), value.clone());
            return Ok(());
        }
        Override::Set(item) => item,
    };
    let Some((key, value)) = item.split_once('=') else {
        return Err(ConfigError::new(source_name, "expected key=value"));
    };
    let key = key.trim();
    if !known_keys().iter().any(|k| k == key) {
        return Err(ConfigError::new(source_name, unknown_key(key)));
    }
    let value = value.trim();
    if value.is_empty() {
        return Err(ConfigError::new(
            source_name,
            format!(
                "{key} has no value; write {key}=VALUE (the built-in default is {})",
                default_of(key)
            ),
        ));
    }
    if value.contains(['\n', '\r']) {
        return Err(ConfigError::new(
            source_name,
            format!("the value of {key} spans lines; give one key=value per --set"),
        ));
    }
    let parsed = match toml_value(value) {
        Some(v) => v,
        None if value.chars().all(|c| c.is_ascii_digit() || "+-._eE".contains(c)) => {
            return Err(ConfigError::new(
                source_name,
                format!(
                    "{key} = {value} is not a number TOML can hold (whole numbers fit in 64 bits, others in an f64)"
                ),
            ));
        }
        None if value.contains(',') => {
            return Err(ConfigError::new(
                source_name,
                format!(
                    "{key} = {value} is not a TOML value; write a list in brackets, each number within 64 bits, as [20, 20]"
                ),
            ));
        }
        None => toml::Value::String(value.to_string()),
    };
    table.insert(key.to_string(), parsed);
    Ok(())
}
