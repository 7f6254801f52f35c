//! `cns-edit render`: a PNG grid of shapes, raymarched on the CPU with the viewport's
//! reference renderer (the same shading as the editor, no GPU or display needed), so anyone
//! can look at what a model makes. [`render_grid`] is shared with `sample` and `eval-recon`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::geometry::tsdf::TsdfParams;
use cns_edit_engine::geometry::{Volume, import, pipeline};
use image::{Rgba, RgbaImage};

use crate::viewport::{OrbitCamera, SdfScene, ViewSettings, ViewUniforms, cpu_reference};

/// Arguments of `cns-edit render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Shapes to draw: meshes or voxel files (.obj, .stl, .ply, .off, .binvox).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Tiles per row (default: about square).
    #[arg(long)]
    pub cols: Option<usize>,
    /// Tile size in pixels.
    #[arg(long, default_value_t = 256)]
    pub tile: u32,
    /// TSDF resolution the shapes are converted at.
    #[arg(long, default_value_t = 64)]
    pub res: usize,
    /// Replace the PNG if it exists.
    #[arg(long)]
    pub force: bool,
}

/// Runs `cns-edit render`.
pub fn render(args: &RenderArgs) -> Result<()> {
    let params = TsdfParams::with_resolution(args.res);
    let mut volumes = Vec::with_capacity(args.inputs.len());
    for input in &args.inputs {
        let shape =
            import::load_shape(input).with_context(|| format!("reading {}", input.display()))?;
        let framed = pipeline::shape_tsdf(&shape, &params, &|_, _| {})
            .with_context(|| format!("converting {}", input.display()))?;
        volumes.push(framed.volume);
    }
    let grid = render_grid(&volumes, args.cols, args.tile);
    save_png(&grid, &args.out, args.force)?;
    println!(
        "{} shapes -> {} ({}x{})",
        volumes.len(),
        args.out.display(),
        grid.width(),
        grid.height()
    );
    Ok(())
}

/// One `tile` x `tile` image of a TSDF over [-1, 1]^3, framed from the editor's default view.
pub fn render_tile(volume: &Volume, tile: u32) -> RgbaImage {
    let truncation = TsdfParams::default().truncation;
    let scene = SdfScene::new(Arc::new(volume.clone()), truncation);
    let mut camera = OrbitCamera::default();
    if let Some((lo, hi)) = scene.bounds {
        camera.frame(lo, hi, 1.0);
    }
    let uniforms = ViewUniforms::new(
        &camera,
        tile as f32,
        tile as f32,
        Some(&scene),
        &ViewSettings::default(),
        true,
    );
    let image = cpu_reference::render(Some(&scene), &uniforms, tile, tile);
    let mut out =
        RgbaImage::from_raw(tile, tile, image.rgba).unwrap_or_else(|| RgbaImage::new(tile, tile));
    // The shader's alpha is a hit mask in some modes: the PNG is opaque.
    for p in out.pixels_mut() {
        p.0[3] = 255;
    }
    out
}

/// Tiles of `volumes` in rows of `cols` (default: about square), rendered in parallel.
pub fn render_grid(volumes: &[Volume], cols: Option<usize>, tile: u32) -> RgbaImage {
    let n = volumes.len().max(1);
    let cols = cols
        .unwrap_or_else(|| (n as f64).sqrt().ceil() as usize)
        .clamp(1, n);
    let rows = n.div_ceil(cols);
    let tiles: Vec<RgbaImage> = std::thread::scope(|s| {
        let handles: Vec<_> = volumes
            .iter()
            .map(|v| s.spawn(move || render_tile(v, tile)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| RgbaImage::new(tile, tile)))
            .collect()
    });
    let gap = 2;
    let width = cols as u32 * (tile + gap) - gap;
    let height = rows as u32 * (tile + gap) - gap;
    let mut grid = RgbaImage::from_pixel(width, height, Rgba([20, 21, 24, 255]));
    for (i, t) in tiles.iter().enumerate() {
        let (x, y) = (
            (i % cols) as u32 * (tile + gap),
            (i / cols) as u32 * (tile + gap),
        );
        image::imageops::overlay(&mut grid, t, i64::from(x), i64::from(y));
    }
    grid
}

/// Writes `image` as a PNG atomically, refusing to replace a file unless `force`.
pub fn save_png(image: &RgbaImage, path: &Path, force: bool) -> Result<()> {
    let mut bytes = Vec::new();
    image
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .context("encoding the PNG")?;
    if path.exists() && !force {
        bail!("{} exists: pass --force to replace it", path.display());
    }
    cns_edit_engine::geometry::atomic::write_atomic(path, force, |w| w.write_all(&bytes))
        .with_context(|| format!("writing {}", path.display()))
}
