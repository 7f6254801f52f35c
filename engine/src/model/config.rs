//! Architecture settings of the shape model, serialised into the JSON config that ships
//! beside the weights.

use serde::{Deserialize, Serialize};

/// The z-conditioned diffusion U-Net (guided-diffusion layout, DiffAE conditioning).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UNetConfig {
    /// Channels of the diffused volume (1: the coarse wavelet approximation).
    pub in_channels: usize,
    /// Channels at the first level; level `l` has `model_channels * channel_mult[l]`.
    pub model_channels: usize,
    /// Channel multiplier per resolution level (each level after the first halves the size).
    pub channel_mult: Vec<usize>,
    /// Residual blocks per level on the way down (the way up has one more per level).
    pub num_res_blocks: usize,
    /// Dimension of the shape code z.
    pub z_dim: usize,
    /// Dimension of the timestep embedding.
    pub time_embed_dim: usize,
    /// Groups of every GroupNorm (must divide every channel count).
    pub groups: usize,
    /// Output block whose activation is the feature volume F that edits act on.
    pub feature_block: usize,
    /// Levels (0 = full resolution) whose res blocks are each followed by self-attention
    /// over the level's cells (guided-diffusion's `attention_resolutions`); the middle block
    /// has one when the deepest level is listed. Empty: none (the shipped model).
    #[serde(default)]
    pub attention_levels: Vec<usize>,
    /// Heads of every attention block (must divide the widths of the attended levels).
    #[serde(default = "default_attention_heads")]
    pub attention_heads: usize,
}

fn default_attention_heads() -> usize {
    1
}

impl Default for UNetConfig {
    /// DESIGN §3's layout scaled to 2 CPU cores: guided-diffusion's blocks with the shape's
    /// 8 coarse channels (16^3) in, multipliers (1, 2, 2) and 2 res blocks per level (9
    /// output blocks, F at the fourth-last, 5: level 1's 32 channels upsampled to the full coarse
    /// resolution), width 16. Measured
    /// here: `features` + backward to z in ~90 ms, so 30 edit steps take ~2.7 s.
    fn default() -> Self {
        Self {
            in_channels: 8,
            model_channels: 16,
            channel_mult: vec![1, 2, 2],
            num_res_blocks: 2,
            z_dim: 256,
            time_embed_dim: 64,
            groups: 8,
            feature_block: 5,
            attention_levels: Vec::new(),
            attention_heads: 1,
        }
    }
}

impl UNetConfig {
    /// Whether the res blocks of `level` are followed by attention.
    pub fn attends(&self, level: usize) -> bool {
        self.attention_levels.contains(&level)
    }

    /// Number of output blocks: `levels * (num_res_blocks + 1)`.
    pub fn num_output_blocks(&self) -> usize {
        self.channel_mult.len() * (self.num_res_blocks + 1)
    }

    /// Channels of output block `j`'s activation.
    pub fn output_block_channels(&self, j: usize) -> usize {
        let per_level = self.num_res_blocks + 1;
        let level = self.channel_mult.len() - 1 - (j / per_level).min(self.channel_mult.len() - 1);
        self.model_channels * self.channel_mult[level]
    }

    /// Spatial downsampling factor of output block `j`'s activation relative to the input.
    pub fn output_block_stride(&self, j: usize) -> usize {
        let per_level = self.num_res_blocks + 1;
        let levels = self.channel_mult.len();
        let level = levels - 1 - (j / per_level).min(levels - 1);
        // The last block of each level but the top one ends with an upsample.
        let upsampled = j % per_level == self.num_res_blocks && level > 0;
        1 << (level - usize::from(upsampled))
    }

    /// Checks the settings for consistency.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |msg: String| Err(crate::Error::Invalid(msg));
        if self.channel_mult.is_empty() || self.model_channels == 0 || self.in_channels == 0 {
            return bad("U-Net needs channels and at least one level".into());
        }
        if self.groups == 0
            || self
                .channel_mult
                .iter()
                .any(|m| !(m * self.model_channels).is_multiple_of(self.groups))
        {
            return bad(format!(
                "GroupNorm groups {} must divide every width",
                self.groups
            ));
        }
        for &level in &self.attention_levels {
            let Some(mult) = self.channel_mult.get(level) else {
                return bad(format!(
                    "attention level {level} does not exist (the U-Net has {} levels)",
                    self.channel_mult.len()
                ));
            };
            if self.attention_heads == 0
                || !(mult * self.model_channels).is_multiple_of(self.attention_heads)
            {
                return bad(format!(
                    "{} attention heads do not divide level {level}'s {} channels",
                    self.attention_heads,
                    mult * self.model_channels
                ));
            }
        }
        if self.feature_block >= self.num_output_blocks() {
            return bad(format!(
                "feature block {} is past the last output block {}",
                self.feature_block,
                self.num_output_blocks() - 1
            ));
        }
        Ok(())
    }
}

impl UNetConfig {
    /// A tiny two-level U-Net (width 8, one res block per level, F at output block 1) for
    /// tests of the mechanics.
    pub fn tiny(in_channels: usize, z_dim: usize) -> Self {
        Self {
            in_channels,
            model_channels: 8,
            channel_mult: vec![1, 2],
            num_res_blocks: 1,
            z_dim,
            time_embed_dim: 16,
            groups: 4,
            feature_block: 1,
            attention_levels: Vec::new(),
            attention_heads: 1,
        }
    }
}

/// The encoder: a shape's coarse volume -> z.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Input channels (the coarse volume's).
    pub in_channels: usize,
    /// Channels at the first level.
    pub model_channels: usize,
    /// Channel multiplier per level; each level after the first halves the size.
    pub channel_mult: Vec<usize>,
    /// Dimension of z.
    pub z_dim: usize,
    /// GroupNorm groups.
    pub groups: usize,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            in_channels: 8,
            model_channels: 32,
            channel_mult: vec![1, 2, 4, 4],
            z_dim: 256,
            groups: 8,
        }
    }
}

/// The detail decoder: coarse volume -> the detail coefficients of the next finer level.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetailConfig {
    /// Input channels (the coarse volume's).
    pub in_channels: usize,
    /// Output channels (7 detail sub-bands per input channel).
    pub out_channels: usize,
    /// Width of the hidden layers.
    pub model_channels: usize,
    /// Residual blocks.
    pub num_res_blocks: usize,
    /// GroupNorm groups.
    pub groups: usize,
}

impl DetailConfig {
    /// True when this decoder is `base` with more residual blocks (the same width, groups and
    /// channels): a decoder that can start as `base` exactly, its added blocks the identity.
    pub fn grows(&self, base: &DetailConfig) -> bool {
        self.num_res_blocks > base.num_res_blocks
            && DetailConfig {
                num_res_blocks: base.num_res_blocks,
                ..self.clone()
            } == *base
    }
}

impl Default for DetailConfig {
    fn default() -> Self {
        Self {
            in_channels: 1,
            out_channels: 7,
            model_channels: 16,
            num_res_blocks: 2,
            groups: 8,
        }
    }
}

/// The sketch: a shape's code z -> an estimate of its coarse volume, where the sampler starts
/// (the estimate noised to [`Self::start_t`], then DDIM from there) instead of at pure noise,
/// which the U-Net alone turns into a shape's gross layout poorly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SketchConfig {
    /// Dimension of z.
    pub z_dim: usize,
    /// Channels of the sketched volume (the coarse volume's).
    pub out_channels: usize,
    /// Channels at the first level; level `l` has `model_channels * channel_mult[l]`.
    pub model_channels: usize,
    /// Channel multiplier per level, coarsest first; each level after the first doubles the
    /// size, and the last is the coarse volume's, so the first is that size over
    /// `2^(levels - 1)`.
    pub channel_mult: Vec<usize>,
    /// GroupNorm groups.
    pub groups: usize,
    /// The timestep the sampler starts at from the sketch (0: the sketch itself is the
    /// sample; the last timestep: pure noise, as without a sketch).
    pub start_t: usize,
}

impl Default for SketchConfig {
    /// Three levels (4^3, 8^3, 16^3 for the 16^3 coarse volume) of widths 64, 32, 16, one
    /// residual block each; the chain starts at t = 400, between the starts measured on the
    /// validation split (the bench model's `TRAINING.md`, session 23; no shipped model has a
    /// sketch).
    fn default() -> Self {
        Self {
            z_dim: 256,
            out_channels: 8,
            model_channels: 16,
            channel_mult: vec![4, 2, 1],
            groups: 8,
            start_t: 400,
        }
    }
}

impl SketchConfig {
    /// Checks the settings against the coarse volume (`channels` of `size`^3) and the
    /// schedule's `timesteps`; an error names the field (`sketch.channel_mult`, ...).
    pub fn validate(&self, channels: usize, size: usize, timesteps: usize) -> crate::Result<()> {
        let bad = |field: &str, msg: String| {
            Err(crate::Error::Invalid(format!(
                "field `sketch.{field}`: {msg}"
            )))
        };
        if self.z_dim == 0 {
            return bad("z_dim", "must be positive".into());
        }
        if self.model_channels == 0 {
            return bad("model_channels", "must be positive".into());
        }
        if self.channel_mult.is_empty() || self.channel_mult.contains(&0) {
            return bad(
                "channel_mult",
                format!("{:?}: needs a level, and no zero", self.channel_mult),
            );
        }
        if self.out_channels != channels {
            return bad(
                "out_channels",
                format!(
                    "{}, but the coarse volume has {channels}",
                    self.out_channels
                ),
            );
        }
        if self.base_size(size).is_none() {
            return bad(
                "channel_mult",
                format!(
                    "{} levels do not halve the coarse size {size} evenly",
                    self.channel_mult.len()
                ),
            );
        }
        if self.groups == 0
            || self
                .channel_mult
                .iter()
                .any(|m| !(m * self.model_channels).is_multiple_of(self.groups))
        {
            return bad("groups", format!("{} must divide every width", self.groups));
        }
        if self.start_t >= timesteps {
            return bad(
                "start_t",
                format!(
                    "{} is past the schedule's last timestep {}",
                    self.start_t,
                    timesteps - 1
                ),
            );
        }
        Ok(())
    }

    /// The size of the first (coarsest) level for a coarse volume of `size`^3: `size` halved
    /// once per level after the first, `None` unless that is exact and at least 1.
    pub fn base_size(&self, size: usize) -> Option<usize> {
        let halvings = u32::try_from(self.channel_mult.len().checked_sub(1)?).ok()?;
        let base = size.checked_shr(halvings)?;
        (base >= 1 && base.checked_shl(halvings) == Some(size)).then_some(base)
    }

    /// A tiny sketch (width 4, two levels) for tests of the mechanics.
    pub fn tiny(out_channels: usize, z_dim: usize) -> Self {
        Self {
            z_dim,
            out_channels,
            model_channels: 4,
            channel_mult: vec![2, 1],
            groups: 4,
            start_t: 400,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_layout_matches_design() {
        let c = UNetConfig::default();
        c.validate().expect("default config is valid");
        assert_eq!(c.num_output_blocks(), 9);
        // F: the fourth-last output block; it ends level 1 with an upsample, so it is at full
        // coarse resolution with level 1's 32 channels, and three blocks follow it.
        assert_eq!(c.feature_block, c.num_output_blocks() - 4);
        assert_eq!(c.output_block_stride(5), 1);
        assert_eq!(c.output_block_channels(5), 32);
        assert_eq!(c.output_block_channels(6), 16);
        assert_eq!(c.output_block_stride(4), 2);
        assert_eq!(c.output_block_stride(0), 4);
        // DESIGN's paper-sized layout: 16 output blocks, F at 12.
        let paper = UNetConfig {
            channel_mult: vec![1, 2, 2, 2],
            num_res_blocks: 3,
            feature_block: 12,
            ..UNetConfig::default()
        };
        assert_eq!(paper.num_output_blocks(), 16);
        assert_eq!(paper.output_block_stride(11), 1);
        assert_eq!(paper.output_block_stride(12), 1);
        assert_eq!(paper.output_block_stride(10), 2);
        let json = serde_json::to_string(&c).expect("serialises");
        assert_eq!(
            serde_json::from_str::<UNetConfig>(&json).expect("parses"),
            c
        );
    }
}
