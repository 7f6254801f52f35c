//! The z-conditioned diffusion U-Net (guided-diffusion layout, DiffAE conditioning), with the
//! pass split at output block J: [`UNet::features`] runs up to and including block J and
//! returns its activation F with everything the rest of the pass needs, and
//! [`UNet::finish`] completes it to the noise prediction. An edit computes F and its gradient
//! with respect to z without running the blocks after J, and the same cut gives the preview.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder};

use super::attention::AttentionBlock;
use super::config::UNetConfig;
use super::embedding::timestep_embedding;
use super::resblock::{Cond, ResBlock, norm, zero_conv3d};
use crate::nn::{Conv3d, Conv3dConfig, GroupNorm, silu, upsample_nearest2x};

#[derive(Clone, Debug)]
enum Layer {
    Res(ResBlock),
    Attn(AttentionBlock),
    Down(Conv3d),
    /// Nearest upsampling by 2 followed by a 3^3 convolution.
    Up(Conv3d),
    Conv(Conv3d),
}

impl Layer {
    fn forward(&self, x: &Tensor, cond: Cond<'_>) -> Result<Tensor> {
        match self {
            Layer::Res(r) => r.forward(x, Some(cond)),
            Layer::Attn(a) => a.forward(x),
            Layer::Down(c) | Layer::Conv(c) => c.forward(x),
            Layer::Up(c) => c.forward(&upsample_nearest2x(x)?),
        }
    }
}

/// One block: layers applied in order.
#[derive(Clone, Debug)]
struct Block(Vec<Layer>);

impl Block {
    fn forward(&self, x: &Tensor, cond: Cond<'_>) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.0 {
            h = layer.forward(&h, cond)?;
        }
        Ok(h)
    }
}

/// The U-Net.
#[derive(Clone, Debug)]
pub struct UNet {
    cfg: UNetConfig,
    time_in: Linear,
    time_out: Linear,
    input_blocks: Vec<Block>,
    middle: Block,
    output_blocks: Vec<Block>,
    out_norm: GroupNorm,
    out_conv: Conv3d,
}

/// The state of a pass cut after output block `block`: F and what the rest needs.
#[derive(Clone, Debug)]
pub struct FeatureCut {
    /// The activation of output block `block`: the feature volume F.
    pub features: Tensor,
    /// The output block F came from.
    pub block: usize,
    emb: Tensor,
    z: Tensor,
    /// Skip activations still to be consumed by the blocks after `block` (last = next).
    skips: Vec<Tensor>,
}

impl UNet {
    /// Builds the network; tensor names follow `vb`'s prefixes.
    pub fn new(vb: VarBuilder, cfg: &UNetConfig) -> Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let mc = cfg.model_channels;
        let ted = cfg.time_embed_dim;
        let time_in = candle_nn::linear(mc, ted, vb.pp("time_embed.0"))?;
        let time_out = candle_nn::linear(ted, ted, vb.pp("time_embed.1"))?;
        let cond = Some((ted, cfg.z_dim));
        let g = cfg.groups;
        let levels = cfg.channel_mult.len();

        let vbi = vb.pp("input_blocks");
        let mut input_blocks = vec![Block(vec![Layer::Conv(Conv3d::new(
            vbi.pp("0").pp("0"),
            cfg.in_channels,
            mc,
            3,
            Conv3dConfig::same(3),
        )?)])];
        let mut skip_channels = vec![mc];
        let mut ch = mc;
        for (level, &mult) in cfg.channel_mult.iter().enumerate() {
            for _ in 0..cfg.num_res_blocks {
                let vbb = vbi.pp(input_blocks.len().to_string());
                let out = mult * mc;
                let mut layers = vec![Layer::Res(ResBlock::new(vbb.pp("0"), ch, out, g, cond)?)];
                if cfg.attends(level) {
                    layers.push(Layer::Attn(AttentionBlock::new(
                        vbb.pp("1"),
                        out,
                        g,
                        cfg.attention_heads,
                    )?));
                }
                input_blocks.push(Block(layers));
                ch = out;
                skip_channels.push(ch);
            }
            if level + 1 < levels {
                let vbb = vbi.pp(input_blocks.len().to_string());
                input_blocks.push(Block(vec![Layer::Down(Conv3d::new(
                    vbb.pp("0"),
                    ch,
                    ch,
                    3,
                    Conv3dConfig::down(3),
                )?)]));
                skip_channels.push(ch);
            }
        }
        let vbm = vb.pp("middle");
        let middle = if cfg.attends(levels - 1) {
            Block(vec![
                Layer::Res(ResBlock::new(vbm.pp("0"), ch, ch, g, cond)?),
                Layer::Attn(AttentionBlock::new(
                    vbm.pp("1"),
                    ch,
                    g,
                    cfg.attention_heads,
                )?),
                Layer::Res(ResBlock::new(vbm.pp("2"), ch, ch, g, cond)?),
            ])
        } else {
            Block(vec![
                Layer::Res(ResBlock::new(vbm.pp("0"), ch, ch, g, cond)?),
                Layer::Res(ResBlock::new(vbm.pp("1"), ch, ch, g, cond)?),
            ])
        };
        let vbo = vb.pp("output_blocks");
        let mut output_blocks = Vec::new();
        for (level, &mult) in cfg.channel_mult.iter().enumerate().rev() {
            for r in 0..=cfg.num_res_blocks {
                let vbb = vbo.pp(output_blocks.len().to_string());
                let skip = skip_channels.pop().ok_or_else(|| {
                    candle_core::Error::Msg("U-Net skip bookkeeping is off".into())
                })?;
                let out = mult * mc;
                let mut layers = vec![Layer::Res(ResBlock::new(
                    vbb.pp("0"),
                    ch + skip,
                    out,
                    g,
                    cond,
                )?)];
                ch = out;
                // Layer names as guided-diffusion's: res block, attention, upsample.
                if cfg.attends(level) {
                    layers.push(Layer::Attn(AttentionBlock::new(
                        vbb.pp("1"),
                        ch,
                        g,
                        cfg.attention_heads,
                    )?));
                }
                if level > 0 && r == cfg.num_res_blocks {
                    layers.push(Layer::Up(Conv3d::new(
                        vbb.pp(layers.len().to_string()),
                        ch,
                        ch,
                        3,
                        Conv3dConfig::same(3),
                    )?));
                }
                output_blocks.push(Block(layers));
            }
        }
        let out_norm = norm(vb.pp("out.0"), ch, g)?;
        let out_conv = zero_conv3d(vb.pp("out.2"), ch, cfg.in_channels, 3)?;
        Ok(Self {
            cfg: cfg.clone(),
            time_in,
            time_out,
            input_blocks,
            middle,
            output_blocks,
            out_norm,
            out_conv,
        })
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &UNetConfig {
        &self.cfg
    }

    /// The timestep embedding MLP applied to `t` (`[batch]`).
    fn embed(&self, t: &Tensor) -> Result<Tensor> {
        let e = timestep_embedding(t, self.cfg.model_channels, 10000.0)?;
        self.time_out.forward(&silu(&self.time_in.forward(&e)?)?)
    }

    /// Predicted noise for `x_t` (`[batch, in, n, n, n]`), timesteps `t` (`[batch]`, float)
    /// and codes `z` (`[batch, z_dim]`).
    pub fn forward(&self, x_t: &Tensor, t: &Tensor, z: &Tensor) -> Result<Tensor> {
        let last = self.output_blocks.len() - 1;
        let cut = self.features(x_t, t, z, last)?;
        self.finish(&cut)
    }

    /// Runs the pass up to and including output block `j`.
    pub fn features(&self, x_t: &Tensor, t: &Tensor, z: &Tensor, j: usize) -> Result<FeatureCut> {
        if j >= self.output_blocks.len() {
            candle_core::bail!(
                "output block {j} does not exist (the U-Net has {})",
                self.output_blocks.len()
            );
        }
        let emb = self.embed(t)?;
        let cond = Cond { emb: &emb, z };
        let mut skips = Vec::with_capacity(self.input_blocks.len());
        let mut h = x_t.clone();
        for block in &self.input_blocks {
            h = block.forward(&h, cond)?;
            skips.push(h.clone());
        }
        h = self.middle.forward(&h, cond)?;
        for block in &self.output_blocks[..=j] {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("U-Net ran out of skips".into()))?;
            h = block.forward(&Tensor::cat(&[&h, &skip], 1)?, cond)?;
        }
        Ok(FeatureCut {
            features: h,
            block: j,
            emb,
            z: z.clone(),
            skips,
        })
    }

    /// Completes a cut pass to the noise prediction. `features` may be replaced (e.g. by an
    /// edited F) as long as its shape is unchanged.
    pub fn finish(&self, cut: &FeatureCut) -> Result<Tensor> {
        let cond = Cond {
            emb: &cut.emb,
            z: &cut.z,
        };
        let mut skips = cut.skips.clone();
        let mut h = cut.features.clone();
        for block in &self.output_blocks[cut.block + 1..] {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("U-Net ran out of skips".into()))?;
            h = block.forward(&Tensor::cat(&[&h, &skip], 1)?, cond)?;
        }
        self.out_conv.forward(&self.out_norm.forward_silu(&h)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn tiny() -> UNetConfig {
        UNetConfig::tiny(1, 4)
    }

    #[test]
    fn forward_shapes_and_cut_equivalence() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let cfg = tiny();
        let net = UNet::new(vb, &cfg).expect("builds");
        // Perturb every weight so zero-initialised layers do not hide bugs.
        for v in varmap.all_vars() {
            let noise = v.as_tensor().randn_like(0.0, 0.1).expect("noise");
            v.set(&noise).expect("set");
        }
        let x = Tensor::randn(0f32, 1.0, (2, 1, 8, 8, 8), &dev).expect("x");
        let t = Tensor::new(&[10f32, 500.0], &dev).expect("t");
        let z = Tensor::randn(0f32, 1.0, (2, 4), &dev).expect("z");
        let eps = net.forward(&x, &t, &z).expect("forward");
        assert_eq!(eps.dims(), &[2, 1, 8, 8, 8]);
        let cut = net
            .features(&x, &t, &z, cfg.feature_block)
            .expect("features");
        assert_eq!(
            cut.features.dims(),
            &[2, cfg.output_block_channels(1), 8, 8, 8]
        );
        let eps2 = net.finish(&cut).expect("finish");
        let diff = (eps - eps2)
            .expect("sub")
            .abs()
            .expect("abs")
            .max_all()
            .expect("max")
            .to_scalar::<f32>()
            .expect("scalar");
        assert!(diff < 1e-5);
        // Output block 0 sits at the coarsest level.
        let c0 = net.features(&x, &t, &z, 0).expect("features");
        assert_eq!(c0.features.dims()[2], 4);
    }

    #[test]
    fn attention_levels_add_blocks_and_keep_the_cut() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let cfg = UNetConfig {
            attention_levels: vec![1],
            attention_heads: 2,
            ..tiny()
        };
        let net = UNet::new(vb, &cfg).expect("builds");
        let names: Vec<String> = varmap
            .data()
            .lock()
            .expect("lock")
            .keys()
            .cloned()
            .collect();
        // Level 1 (the deepest): its input res block, the middle and its output blocks.
        for name in [
            "input_blocks.3.1.qkv.weight",
            "middle.1.proj_out.weight",
            "middle.2.conv1.weight",
            "output_blocks.0.1.norm.weight",
            "output_blocks.1.1.qkv.bias",
            "output_blocks.1.2.weight",
        ] {
            assert!(names.iter().any(|n| n == name), "{name} missing: {names:?}");
        }
        assert!(!names.iter().any(|n| n.starts_with("output_blocks.2.1.qkv")));
        for v in varmap.all_vars() {
            let noise = v.as_tensor().randn_like(0.0, 0.1).expect("noise");
            v.set(&noise).expect("set");
        }
        let x = Tensor::randn(0f32, 1.0, (1, 1, 8, 8, 8), &dev).expect("x");
        let t = Tensor::new(&[300f32], &dev).expect("t");
        let z = Tensor::randn(0f32, 1.0, (1, 4), &dev).expect("z");
        let eps = net.forward(&x, &t, &z).expect("forward");
        let cut = net.features(&x, &t, &z, 1).expect("features");
        let diff = (eps - net.finish(&cut).expect("finish"))
            .expect("sub")
            .abs()
            .expect("abs")
            .max_all()
            .expect("max")
            .to_scalar::<f32>()
            .expect("s");
        assert!(diff < 1e-5);
        assert!(
            UNetConfig {
                attention_levels: vec![2],
                ..tiny()
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn gradient_reaches_z_only_when_weights_are_constants() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let cfg = tiny();
        UNet::new(vb, &cfg).expect("builds");
        for v in varmap.all_vars() {
            let noise = v.as_tensor().randn_like(0.0, 0.1).expect("noise");
            v.set(&noise).expect("set");
        }
        // Rebuild from detached copies: constants, as loaded weights are.
        let tensors: std::collections::HashMap<String, Tensor> = varmap
            .data()
            .lock()
            .expect("lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        let net = UNet::new(vb, &cfg).expect("builds from tensors");
        let x = Tensor::randn(0f32, 1.0, (1, 1, 8, 8, 8), &dev).expect("x");
        let t = Tensor::new(&[200f32], &dev).expect("t");
        let z = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, 4), &dev).expect("z")).expect("var");
        let cut = net
            .features(&x, &t, z.as_tensor(), cfg.feature_block)
            .expect("features");
        let loss = cut.features.abs().expect("abs").sum_all().expect("sum");
        let grads = loss.backward().expect("backward");
        let gz = grads.get(z.as_tensor()).expect("z has a gradient");
        let norm = gz
            .sqr()
            .expect("sqr")
            .sum_all()
            .expect("sum")
            .to_scalar::<f32>()
            .expect("s");
        assert!(norm > 0.0);
    }
}
