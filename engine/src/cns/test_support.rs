//! Shared test fixtures: a tiny seeded U-Net.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use crate::diffusion::{SeededRng, randn_like};
use crate::model::{UNet, UNetConfig};

/// A 2-channel U-Net on 8^3 inputs with seeded random weights (constants), F at block 1.
pub fn tiny_unet() -> UNet {
    let cfg = UNetConfig::tiny(2, 8);
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    UNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).expect("builds");
    let mut rng = SeededRng::new(5);
    let tensors: HashMap<String, Tensor> = varmap
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| {
            let t = (randn_like(v.as_tensor(), &mut rng).expect("noise") * 0.2).expect("scale");
            (k.clone(), t)
        })
        .collect();
    UNet::new(VarBuilder::from_tensors(tensors, DType::F32, &dev), &cfg).expect("builds")
}

/// A tiny shape model (every width 8, 8 coarse channels at 16^3 for 64^3 TSDFs, z_dim 16)
/// with seeded random weights and identity normalisations.
pub fn tiny_model() -> crate::model::ShapeModel {
    use crate::data::representation::Normalization;
    use crate::model::{ModelConfig, ShapeModel};
    let cfg = ModelConfig {
        coarse_norm: Some(Normalization::identity(8)),
        fine_norm: vec![Normalization::identity(7)],
        ..ModelConfig::tiny(8, 16)
    };
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    ShapeModel::from_var_builder(
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
        cfg.clone(),
    )
    .expect("builds");
    let mut rng = SeededRng::new(11);
    let mut names: Vec<String> = varmap
        .data()
        .lock()
        .expect("lock")
        .keys()
        .cloned()
        .collect();
    names.sort();
    let data = varmap.data().lock().expect("lock");
    let tensors: HashMap<String, Tensor> = names
        .iter()
        .map(|k| {
            let v = &data[k];
            let t = (randn_like(v.as_tensor(), &mut rng).expect("noise") * 0.1).expect("scale");
            (k.clone(), t)
        })
        .collect();
    ShapeModel::from_var_builder(VarBuilder::from_tensors(tensors, DType::F32, &dev), cfg)
        .expect("builds")
}
