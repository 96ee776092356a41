//! NEAT network and controller configuration, with the official defaults.

use crate::check::{check_keys, Rule};
pub use neat_control::config::{ControllerConfig, PidGains};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors from loading or validating a configuration file: a
/// [`NeatConfig`], and the runtime's configuration (`neat-runtime`'s
/// `RuntimeConfigError`).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// The file that failed.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The TOML did not parse or named an unknown field; the message names the key.
    #[error("config {origin}: {message}")]
    Parse {
        /// File name or `<string>`.
        origin: String,
        /// Parser message, naming the offending key and position.
        message: String,
    },
    /// A field holds a value the model cannot use.
    #[error("config field `{field}` = {value}: {reason}")]
    Invalid {
        /// Dotted path of the field, e.g. `controller.turn.n`.
        field: String,
        /// The value found, as text.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A size or count lies outside the range the model and runtime support.
    #[error("config field `{field}` = {value}: must be in {min}..={max}")]
    OutOfRange {
        /// Dotted path of the field.
        field: &'static str,
        /// The value found.
        value: u64,
        /// Smallest accepted value.
        min: u64,
        /// Largest accepted value (a named bound of this module).
        max: u64,
    },
}

/// Longest configuration file read, bytes (`NEAT`, runtime and controller
/// configs are a few kB): a larger file, or a device such as `/dev/zero`,
/// is refused before it is read into memory.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads a text file of at most `max_bytes`, refusing a longer one (with
/// `InvalidData`, naming the limit) without reading past the limit.
pub fn read_text_bounded(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(max_bytes + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > max_bytes {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("longer than {max_bytes} bytes (MAX_CONFIG_BYTES)"),
        ));
    }
    Ok(text)
}

/// Largest `crop_px` accepted (official 256): bounds the encoder input and token count.
pub const MAX_CROP_PX: u32 = 512;
/// Largest image downscale factor accepted.
pub const MAX_SCALE: u32 = 8;
/// Largest `seq_len` accepted.
pub const MAX_SEQ_LEN: usize = 4;
/// Largest number of semantic classes accepted (official 5).
pub const MAX_NUM_CLASS: usize = 64;
/// Largest number of transformer blocks accepted (official 2).
pub const MAX_N_LAYER: usize = 12;
/// Largest MLP expansion factor accepted (official 4).
pub const MAX_BLOCK_EXP: usize = 8;
/// Largest number of unrolled attention iterations accepted (official 2).
pub const MAX_ATTENTION_ITERS: usize = 8;
/// Largest field hidden width accepted (official 128).
pub const MAX_ONET_HIDDEN_SIZE: usize = 1024;
/// Largest number of ResNet blocks per field branch accepted (official 5).
pub const MAX_ONET_BLOCKS: usize = 16;
/// Largest plan grid side accepted (official 1).
pub const MAX_PLAN_POINTS: usize = 16;
/// Largest number of plan refinement passes accepted (official 1).
pub const MAX_PLAN_ITERS: usize = 8;
/// Largest light grid side accepted, per axis (official 16 x 32).
pub const MAX_LIGHT_STEPS: usize = 64;
/// Largest BEV scene side accepted, pixels (official 256).
pub const MAX_AXIS_PX: f32 = 4096.0;

/// The NEAT network configuration (official `GlobalConfig` defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NeatConfig {
    /// Number of cameras: 3 (front, left -60 deg, right +60 deg) or 1 (front).
    pub num_camera: usize,
    /// Input time steps per camera.
    pub seq_len: usize,
    /// Future waypoints predicted.
    pub pred_len: usize,
    /// Image downscale factor before the crop.
    pub scale: u32,
    /// Side of the square centre crop fed to the encoder, pixels.
    pub crop_px: u32,
    /// BEV resolution, metres per pixel (official 1/5.5).
    pub resolution_m_per_px: f32,
    /// Width/height of the BEV scene, pixels.
    pub axis_px: f32,
    /// Offset of the ego origin along BEV y, pixels.
    pub offset_px: f32,
    /// Semantic classes: unlabeled, obstacle, road, red light, green light.
    pub num_class: usize,
    /// Vertical anchors of the encoder's average pool.
    pub vert_anchors: usize,
    /// Horizontal anchors of the encoder's average pool.
    pub horz_anchors: usize,
    /// Transformer blocks.
    pub n_layer: usize,
    /// Token width.
    pub n_embd: usize,
    /// Attention heads.
    pub n_head: usize,
    /// MLP expansion factor of each transformer block.
    pub block_exp: usize,
    /// Recurrent attention iterations of the field (unrolled in ONNX).
    pub attention_iters: usize,
    /// Hidden width of the field's ResNet blocks.
    pub onet_hidden_size: usize,
    /// ResNet blocks per field branch.
    pub onet_blocks: usize,
    /// Plan grid points per side.
    pub plan_points: usize,
    /// Fraction of the BEV axis covered by the plan grid.
    pub plan_scale: f32,
    /// Refinement passes of the plan grid per frame.
    pub plan_iters: usize,
    /// Light grid samples to the right of the vehicle.
    pub light_x_steps: usize,
    /// Light grid samples in front of the vehicle.
    pub light_y_steps: usize,
    /// Class index meaning "red light" in the occupancy output.
    pub red_light_class: usize,
    /// Controller constants.
    pub controller: ControllerConfig,
}

impl Default for NeatConfig {
    fn default() -> Self {
        Self {
            num_camera: 3,
            seq_len: 1,
            pred_len: 4,
            scale: 1,
            crop_px: 256,
            resolution_m_per_px: 1.0 / 5.5,
            axis_px: 256.0,
            offset_px: 128.0,
            num_class: 5,
            vert_anchors: 8,
            horz_anchors: 8,
            n_layer: 2,
            n_embd: 512,
            n_head: 4,
            block_exp: 4,
            attention_iters: 2,
            onet_hidden_size: 128,
            onet_blocks: 5,
            plan_points: 1,
            plan_scale: 0.1,
            plan_iters: 1,
            light_x_steps: 16,
            light_y_steps: 32,
            red_light_class: 3,
            controller: ControllerConfig::default(),
        }
    }
}

fn invalid(field: &'static str, value: impl ToString, reason: &'static str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason,
    }
}

fn in_range(field: &'static str, v: usize, min: usize, max: usize) -> Result<(), ConfigError> {
    if (min..=max).contains(&v) {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value: v as u64,
            min: min as u64,
            max: max as u64,
        })
    }
}

/// Checks `(field, value, rule)` rows in order (see [`check_keys`]).
fn check_fields(keys: &[(&'static str, f32, Rule)]) -> Result<(), ConfigError> {
    check_keys(keys, invalid)
}

impl NeatConfig {
    /// Parses a TOML document; missing fields take the official defaults.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = read_text_bounded(path, MAX_CONFIG_BYTES).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks every field the exporter and runtime depend on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.num_camera == 1 || self.num_camera == 3) {
            return Err(invalid("num_camera", self.num_camera, "must be 1 or 3"));
        }
        in_range("seq_len", self.seq_len, 1, MAX_SEQ_LEN)?;
        in_range("pred_len", self.pred_len, 2, crate::decode::MAX_PRED_LEN)?;
        in_range("scale", self.scale as usize, 1, MAX_SCALE as usize)?;
        in_range("crop_px", self.crop_px as usize, 32, MAX_CROP_PX as usize)?;
        if !self.crop_px.is_multiple_of(32) {
            return Err(invalid(
                "crop_px",
                self.crop_px,
                "must be a positive multiple of 32",
            ));
        }
        check_fields(&[
            (
                "resolution_m_per_px",
                self.resolution_m_per_px,
                Rule::Positive,
            ),
            ("axis_px", self.axis_px, Rule::Positive),
        ])?;
        if self.axis_px > MAX_AXIS_PX {
            return Err(invalid(
                "axis_px",
                self.axis_px,
                "must be <= MAX_AXIS_PX (4096)",
            ));
        }
        check_fields(&[("offset_px", self.offset_px, Rule::Finite)])?;
        in_range("num_class", self.num_class, 2, MAX_NUM_CLASS)?;
        if self.num_class <= self.red_light_class {
            return Err(invalid(
                "num_class",
                self.num_class,
                "must exceed red_light_class",
            ));
        }
        let max_anchors = (self.crop_px / 32) as usize;
        in_range("vert_anchors", self.vert_anchors, 1, max_anchors)?;
        in_range("horz_anchors", self.horz_anchors, 1, max_anchors)?;
        if self.n_embd != 512 {
            return Err(invalid(
                "n_embd",
                self.n_embd,
                "must be 512 (ResNet-34 layer4 width)",
            ));
        }
        if self.n_head == 0 || !self.n_embd.is_multiple_of(self.n_head) {
            return Err(invalid("n_head", self.n_head, "must divide n_embd"));
        }
        in_range("n_layer", self.n_layer, 1, MAX_N_LAYER)?;
        in_range("block_exp", self.block_exp, 1, MAX_BLOCK_EXP)?;
        in_range(
            "attention_iters",
            self.attention_iters,
            1,
            MAX_ATTENTION_ITERS,
        )?;
        in_range(
            "onet_hidden_size",
            self.onet_hidden_size,
            1,
            MAX_ONET_HIDDEN_SIZE,
        )?;
        in_range("onet_blocks", self.onet_blocks, 1, MAX_ONET_BLOCKS)?;
        in_range("plan_points", self.plan_points, 1, MAX_PLAN_POINTS)?;
        check_fields(&[("plan_scale", self.plan_scale, Rule::Positive)])?;
        in_range("plan_iters", self.plan_iters, 1, MAX_PLAN_ITERS)?;
        in_range("light_x_steps", self.light_x_steps, 1, MAX_LIGHT_STEPS)?;
        in_range("light_y_steps", self.light_y_steps, 1, MAX_LIGHT_STEPS)?;
        self.validate_controller()
    }

    fn validate_controller(&self) -> Result<(), ConfigError> {
        let c = &self.controller;
        check_fields(&[
            ("controller.aim_dist_m", c.aim_dist_m, Rule::Positive),
            ("controller.angle_thresh", c.angle_thresh, Rule::Finite),
            ("controller.dist_thresh_m", c.dist_thresh_m, Rule::Finite),
        ])?;
        for (field, g) in [("controller.turn", &c.turn), ("controller.speed", &c.speed)] {
            for v in [g.kp, g.ki, g.kd] {
                if !v.is_finite() {
                    return Err(invalid(field, v, "gains must be finite"));
                }
            }
            if g.n < 2 || g.n > 256 {
                return Err(invalid(field, g.n, "window n must be in 2..=256"));
            }
        }
        check_fields(&[
            ("controller.red_light_mult", c.red_light_mult, Rule::Unit),
            (
                "controller.max_throttle",
                c.max_throttle,
                Rule::UnitOpenBelow,
            ),
            (
                "controller.brake_speed_mps",
                c.brake_speed_mps,
                Rule::Finite,
            ),
            ("controller.brake_ratio", c.brake_ratio, Rule::Positive),
            (
                "controller.clip_delta_mps",
                c.clip_delta_mps,
                Rule::Positive,
            ),
        ])
    }

    /// Tokens per camera image (`vert_anchors * horz_anchors`).
    pub fn anchors(&self) -> usize {
        self.vert_anchors * self.horz_anchors
    }

    /// Total tokens the encoder emits (`num_camera * seq_len * anchors`).
    pub fn num_tokens(&self) -> usize {
        self.num_camera * self.seq_len * self.anchors()
    }

    /// Images fed to the encoder per frame (`num_camera * seq_len`).
    pub fn num_images(&self) -> usize {
        self.num_camera * self.seq_len
    }

    /// Time steps covered by the plan grid (`seq_len + pred_len`).
    pub fn tot_len(&self) -> usize {
        self.seq_len + self.pred_len
    }

    /// Queries in the plan grid (`plan_points^2 * tot_len`).
    pub fn plan_queries(&self) -> usize {
        self.plan_points * self.plan_points * self.tot_len()
    }

    /// Queries in the light grid (`light_x_steps * light_y_steps`).
    pub fn light_queries(&self) -> usize {
        self.light_x_steps * self.light_y_steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_official_and_valid() {
        let c = NeatConfig::default();
        c.validate().unwrap();
        assert_eq!(c.num_tokens(), 192);
        assert_eq!(c.plan_queries(), 5);
        assert_eq!(c.light_queries(), 512);
        assert_eq!(c.controller.turn.n, 40);
    }

    #[test]
    fn toml_overrides_and_defaults() {
        let c = NeatConfig::from_toml_str(
            "attention_iters = 3\n[controller]\nmax_throttle = 0.5\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.attention_iters, 3);
        assert_eq!(c.controller.max_throttle, 0.5);
        assert_eq!(c.crop_px, 256);
    }

    #[test]
    fn unknown_field_is_named() {
        let e = NeatConfig::from_toml_str("atention_iters = 3\n", "t").unwrap_err();
        assert!(e.to_string().contains("atention_iters"), "{e}");
    }

    #[test]
    fn invalid_values_name_the_field() {
        let e = NeatConfig::from_toml_str("attention_iters = 0\n", "t").unwrap_err();
        assert!(e.to_string().contains("`attention_iters`"), "{e}");
        let e = NeatConfig::from_toml_str("[controller.turn]\nkp=1.0\nki=0.0\nkd=0.0\nn=1\n", "t")
            .unwrap_err();
        assert!(e.to_string().contains("controller.turn"), "{e}");
        let e = NeatConfig::from_toml_str("resolution_m_per_px = nan\n", "t").unwrap_err();
        assert!(e.to_string().contains("resolution_m_per_px"), "{e}");
    }

    #[test]
    fn sizes_have_named_upper_bounds() {
        for (text, field) in [
            ("light_x_steps = 100000\n", "light_x_steps"),
            ("light_y_steps = 65\n", "light_y_steps"),
            ("onet_hidden_size = 1000000\n", "onet_hidden_size"),
            ("onet_blocks = 17\n", "onet_blocks"),
            ("n_layer = 100\n", "n_layer"),
            ("block_exp = 1000\n", "block_exp"),
            ("num_class = 100000\n", "num_class"),
            ("crop_px = 32768\n", "crop_px"),
            ("scale = 1000\n", "scale"),
            ("seq_len = 1000\n", "seq_len"),
            ("axis_px = 1e9\n", "axis_px"),
        ] {
            let e = NeatConfig::from_toml_str(text, "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{field}`")), "{text}: {e}");
        }
        let e = NeatConfig::from_toml_str("light_x_steps = 65\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("1..={MAX_LIGHT_STEPS}")), "{e}");
        let big = NeatConfig {
            light_x_steps: MAX_LIGHT_STEPS,
            light_y_steps: MAX_LIGHT_STEPS,
            crop_px: MAX_CROP_PX,
            ..NeatConfig::default()
        };
        big.validate().unwrap();
    }

    #[test]
    fn a_config_file_past_the_size_bound_is_refused_before_it_is_read() {
        let dir = std::env::temp_dir().join(format!("neat-cfg-bound-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; MAX_CONFIG_BYTES as usize + 1]).unwrap();
        let e = NeatConfig::from_file(&big).unwrap_err().to_string();
        assert!(e.contains("MAX_CONFIG_BYTES"), "{e}");
        let ok = dir.join("ok.toml");
        std::fs::write(&ok, "").unwrap();
        assert!(NeatConfig::from_file(&ok).is_ok());
        let zero = read_text_bounded(Path::new("/dev/zero"), 1024).unwrap_err();
        assert_eq!(zero.kind(), std::io::ErrorKind::InvalidData);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
