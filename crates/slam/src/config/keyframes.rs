//! `[keyframes]`: the keyframe policy a session is given, each policy with its own settings.
//!
//! In TOML the section stays flat: `policy` names the policy, `window_size` is every policy's,
//! and the other fields are the named policy's own (a built-in policy refuses fields it does
//! not have; a registered policy of the user's gets them as a table):
//!
//! ```toml
//! [keyframes]
//! policy = "every-k"
//! window_size = 8
//! k = 3
//! ```

use serde::{Deserialize, Serialize};

/// The name of the paper's dual keyframe policy ([`KeyframePolicyConfig::Dual`]).
pub const DUAL_POLICY: &str = "dual";
/// The name of the every-k-th-frame policy ([`KeyframePolicyConfig::EveryK`]).
pub const EVERY_K_POLICY: &str = "every-k";

/// Which keyframe policy, and its settings.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeConfig {
    /// Most keyframes in the mapping window (every policy's).
    pub window_size: usize,
    /// The policy with its own settings.
    pub policy: KeyframePolicyConfig,
}

/// A keyframe policy and its own settings: the built-in ones, or one registered by name with
/// [`crate::PolicyRegistry::register`].
#[derive(Debug, Clone, PartialEq)]
pub enum KeyframePolicyConfig {
    /// `dual`: the paper's motion filter and information filter.
    Dual(DualConfig),
    /// `every-k`: every k-th frame tracked and made a window keyframe.
    EveryK(EveryKConfig),
    /// A policy of the user's, built by the registry under `name`; `table` holds the section's
    /// other fields as written (its maker reads them, e.g. with `table.clone().try_into()`).
    Custom {
        /// The registered name.
        name: String,
        /// The fields of `[keyframes]` besides `policy` and `window_size`.
        table: toml::Table,
    },
}

/// The settings of the dual keyframe policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DualConfig {
    /// Motion filter threshold, 1/8-resolution pixels.
    pub motion_threshold: f32,
    /// Motion filter maximum frame interval.
    pub max_motion_interval: usize,
    /// Information filter: relative complement threshold for a new information keyframe.
    pub rc_threshold: f32,
    /// Information filter: a motion keyframe this many frames after the last information
    /// keyframe enters the window anyway (minimum mapping frame distance).
    pub min_mapping_distance: usize,
    /// Information filter: a motion keyframe enters the window when the map covers less than
    /// this share of its pixels (rendered opacity above
    /// [`crate::tracking::COVERED_OPACITY`]): the view is leaving the map. RC alone cannot
    /// see that, since only mapped Gaussians are ever visible (0 = never).
    pub min_coverage: f32,
    /// Information filter: a tracked frame whose sharpness ([`motiongs_core::RgbImage::sharpness`],
    /// the mean squared luminance gradient) is below this fraction of the median of the
    /// [`crate::policy::SHARPNESS_HISTORY`] frames before it is motion-blurred and does not
    /// enter the window when a trigger asks for it: the next tracked frame that triggers does,
    /// after at most [`crate::policy::MAX_BLUR_DEFERRALS`] deferrals in a row (0 = never
    /// deferred, the paper's).
    pub min_relative_sharpness: f32,
    /// A window member leaves when its overlap coefficient with the new keyframe is at most this.
    pub overlap_threshold: f32,
    /// ... or when its displacement from the previous information keyframe is below this (m).
    pub min_displacement: f64,
    /// A safetensors file with DROID-SLAM's network weights (`fnet.*`, `cnet.*`, `update.*`)
    /// for the motion filter; absent: the weight-free features. A relative path is taken from
    /// the working directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub droid_weights: Option<std::path::PathBuf>,
}

/// The settings of the every-k policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EveryKConfig {
    /// Track every k-th frame and make every tracked frame a window keyframe.
    pub k: usize,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { window_size: 8, policy: KeyframePolicyConfig::Dual(DualConfig::default()) }
    }
}

impl Default for DualConfig {
    fn default() -> Self {
        Self {
            motion_threshold: 1.5,
            max_motion_interval: 10,
            rc_threshold: 0.15,
            min_mapping_distance: 30,
            min_coverage: 0.9,
            min_relative_sharpness: 0.0,
            overlap_threshold: 0.3,
            min_displacement: 0.02,
            droid_weights: None,
        }
    }
}

impl Default for EveryKConfig {
    fn default() -> Self {
        Self { k: 5 }
    }
}

impl KeyframePolicyConfig {
    /// The policy `name` with its default settings (a name no built-in policy has is a
    /// [`KeyframePolicyConfig::Custom`] one with no fields).
    pub fn named(name: &str) -> Self {
        match name {
            DUAL_POLICY => Self::Dual(DualConfig::default()),
            EVERY_K_POLICY => Self::EveryK(EveryKConfig::default()),
            _ => Self::Custom { name: name.to_string(), table: toml::Table::new() },
        }
    }

    /// The policy's name, as `keyframes.policy` gives it.
    pub fn name(&self) -> &str {
        match self {
            Self::Dual(_) => DUAL_POLICY,
            Self::EveryK(_) => EVERY_K_POLICY,
            Self::Custom { name, .. } => name,
        }
    }

    /// From the policy's name and its fields; a built-in policy refuses fields it lacks.
    fn from_fields(name: String, fields: toml::Table) -> Result<Self, toml::de::Error> {
        Ok(match name.as_str() {
            DUAL_POLICY => Self::Dual(toml::Value::Table(fields).try_into()?),
            EVERY_K_POLICY => Self::EveryK(toml::Value::Table(fields).try_into()?),
            _ => Self::Custom { name, table: fields },
        })
    }
}

impl KeyframeConfig {
    /// The dual policy's settings, when that is the policy.
    pub fn dual(&self) -> Option<&DualConfig> {
        match &self.policy {
            KeyframePolicyConfig::Dual(d) => Some(d),
            _ => None,
        }
    }

    /// The dual policy's settings to change, when that is the policy.
    pub fn dual_mut(&mut self) -> Option<&mut DualConfig> {
        match &mut self.policy {
            KeyframePolicyConfig::Dual(d) => Some(d),
            _ => None,
        }
    }

    /// The section as one flat table: `policy`, `window_size` and the policy's fields.
    fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("the keyframe settings serialise to a table")
    }

    /// The section that a file's `[keyframes]` (`given`) is merged over: `base`'s own, or
    /// only its `window_size` when the file names another policy (the other policy's fields
    /// take their defaults, not the base policy's).
    pub(super) fn base_table_for(base: &KeyframeConfig, given: Option<&toml::Value>) -> toml::Table {
        let named = given.and_then(|g| g.get("policy")).and_then(toml::Value::as_str);
        match named {
            Some(name) if name != base.policy.name() => {
                let mut t = toml::Table::new();
                t.insert("window_size".into(), toml::Value::Integer(i64::try_from(base.window_size).unwrap_or(i64::MAX)));
                t
            }
            _ => base.to_table(),
        }
    }
}

/// The flat `[keyframes]` section as written: the policy's name and the window first.
#[derive(Serialize)]
struct Flat<'a, T: Serialize> {
    policy: &'a str,
    window_size: usize,
    #[serde(flatten)]
    fields: &'a T,
}

impl Serialize for KeyframeConfig {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (policy, window_size) = (self.policy.name(), self.window_size);
        match &self.policy {
            KeyframePolicyConfig::Dual(d) => Flat { policy, window_size, fields: d }.serialize(s),
            KeyframePolicyConfig::EveryK(e) => Flat { policy, window_size, fields: e }.serialize(s),
            KeyframePolicyConfig::Custom { table, .. } => Flat { policy, window_size, fields: table }.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for KeyframeConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut fields = toml::Table::deserialize(d)?;
        let window_size = match fields.remove("window_size") {
            Some(v) => v.try_into::<usize>().map_err(|e| D::Error::custom(format!("keyframes.window_size: {e}")))?,
            None => KeyframeConfig::default().window_size,
        };
        let name = match fields.remove("policy") {
            Some(v) => v.try_into::<String>().map_err(|e| D::Error::custom(format!("keyframes.policy: {e}")))?,
            None => DUAL_POLICY.to_string(),
        };
        let context = format!("keyframes (policy '{name}')");
        let policy = KeyframePolicyConfig::from_fields(name, fields).map_err(|e| D::Error::custom(format!("{context}: {}", e.to_string().trim_end())))?;
        Ok(KeyframeConfig { window_size, policy })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<KeyframeConfig, toml::de::Error> {
        toml::from_str(text)
    }

    #[test]
    fn each_policy_reads_its_own_fields_and_round_trips() {
        let every = parse("policy = \"every-k\"\nwindow_size = 4\nk = 3\n").unwrap();
        assert_eq!(every, KeyframeConfig { window_size: 4, policy: KeyframePolicyConfig::EveryK(EveryKConfig { k: 3 }) });
        let dual = parse("motion_threshold = 0.5\n").unwrap();
        assert_eq!(dual.dual().unwrap(), &DualConfig { motion_threshold: 0.5, ..DualConfig::default() });
        assert_eq!(dual.window_size, 8);
        let custom = parse("policy = \"mine\"\nwindow_size = 3\nstride = 4\nlabel = \"x\"\n").unwrap();
        match &custom.policy {
            KeyframePolicyConfig::Custom { name, table } => {
                assert_eq!(name, "mine");
                assert_eq!(table.get("stride").and_then(toml::Value::as_integer), Some(4));
                assert_eq!(table.len(), 2, "{table:?}");
            }
            other => panic!("{other:?}"),
        }
        for c in [every, dual, custom] {
            assert_eq!(parse(&toml::to_string(&c).unwrap()).unwrap(), c);
        }
    }

    #[test]
    fn a_built_in_policy_refuses_another_policys_fields() {
        let mut failures = Vec::new();
        for (text, expected) in [
            ("policy = \"every-k\"\nmotion_threshold = 0.5\n", "motion_threshold"),
            ("policy = \"dual\"\nk = 3\n", "`k`"),
            ("window_size = -1\n", "keyframes.window_size"),
            ("policy = 3\n", "keyframes.policy"),
        ] {
            match parse(text) {
                Ok(c) => failures.push(format!("{text:?} accepted: {c:?}")),
                Err(e) if !e.to_string().contains(expected) => failures.push(format!("{text:?}: {e}")),
                Err(_) => {}
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn a_file_naming_another_policy_merges_over_the_base_window_only() {
        let base = KeyframeConfig { window_size: 5, policy: KeyframePolicyConfig::Dual(DualConfig { motion_threshold: 0.75, ..DualConfig::default() }) };
        let other: toml::Value = toml::from_str("policy = \"every-k\"").unwrap();
        let t = KeyframeConfig::base_table_for(&base, Some(&other));
        assert_eq!(t.keys().collect::<Vec<_>>(), ["window_size"]);
        let same: toml::Value = toml::from_str("policy = \"dual\"").unwrap();
        assert_eq!(KeyframeConfig::base_table_for(&base, Some(&same)), base.to_table());
        assert_eq!(KeyframeConfig::base_table_for(&base, None), base.to_table());
    }
}
