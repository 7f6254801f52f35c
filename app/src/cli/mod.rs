//! Command-line interface: argument parsing and the headless subcommands.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use cns_edit_engine::geometry::{export, import, pipeline, tsdf::TsdfParams};

use crate::progress::Progress;

pub mod dataset;
pub mod edit;
pub mod eval;
pub mod eval_recon;
pub mod eval_samples;
pub mod export_model;
pub mod fit_limits;
pub mod latent;
pub mod render;
pub mod sample;
pub mod train;

/// CNS-Edit: edit 3D shapes in a learned shape space.
///
/// Without a subcommand, opens the editor window (on FILE if given). Subcommands run headless.
#[derive(Debug, Parser)]
#[command(name = "cns-edit", version, about, long_about = None)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Cli {
    /// Headless command to run; none opens the editor.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// A shape (mesh, voxels), latent (.cnslatent) or session (.cnssession) to open in the
    /// editor in place of the demo shape.
    #[arg(value_name = "FILE")]
    pub file: Option<std::path::PathBuf>,
    /// The editor's document resolution: opened shapes are held as an exact TSDF on a
    /// `res`^3 grid (64-256), shown, picked and exported at it.
    #[arg(long, default_value_t = cns_edit_engine::edit::composite::DEFAULT_RESOLUTION)]
    pub res: usize,
}

/// The headless subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Convert a mesh or voxel file: import -> TSDF -> surface -> export.
    Convert(ConvertArgs),
    /// Print statistics of a mesh or voxel file.
    Info(InfoArgs),
    /// Train the shape model (encoder + diffusion U-Net + detail decoder) on a category.
    Train(crate::cli::train::TrainArgs),
    /// Apply an edit spec (JSON) to a mesh, voxel file or saved latent.
    Edit(crate::cli::edit::EditArgs),
    /// Encode a mesh or voxel file into a latent (.cnslatent) of the model.
    Encode(crate::cli::latent::EncodeArgs),
    /// Decode a latent (.cnslatent) into a mesh.
    Decode(crate::cli::latent::DecodeArgs),
    /// Turn a training run's checkpoint into a model folder (weights, config, code prior).
    ExportModel(crate::cli::export_model::ExportArgs),
    /// Reconstruct the validation split and report IoU, Chamfer distance and time per shape.
    EvalRecon(crate::cli::eval_recon::EvalReconArgs),
    /// Draw samples from the prior and judge them against the validation split (MMD,
    /// coverage, 1-NNA by Chamfer distance).
    EvalSamples(crate::cli::eval_samples::EvalSamplesArgs),
    /// Measure how well the model knows its validation shapes; write the limits the editor
    /// judges opened shapes by.
    FitLimits(crate::cli::fit_limits::FitLimitsArgs),
    /// Run an edit benchmark suite with our method and the baselines: CSV, markdown, renders.
    Eval(crate::cli::eval::EvalArgs),
    /// Draw new shapes from a model's prior: meshes and a PNG grid.
    Sample(crate::cli::sample::SampleArgs),
    /// Render shapes into a PNG grid on the CPU (headless).
    Render(crate::cli::render::RenderArgs),
}

/// Arguments of `cns-edit convert`.
#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// Input file (.obj, .stl, .ply, .off, .binvox).
    pub input: PathBuf,
    /// Output file (.glb, .gltf, .obj, .stl).
    pub output: PathBuf,
    /// TSDF resolution (cells per axis).
    #[arg(long, default_value_t = 64)]
    pub res: usize,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    pub force: bool,
    /// Write the output in the canonical frame instead of the input's.
    #[arg(long)]
    pub canonical: bool,
}

/// Arguments of `cns-edit info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Input file (.obj, .stl, .ply, .off, .binvox).
    pub input: PathBuf,
}

/// Runs a headless subcommand.
pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Convert(args) => convert(&args),
        Command::Info(args) => info(&args),
        Command::Train(args) => crate::cli::train::train(&args),
        Command::Edit(args) => crate::cli::edit::edit(&args),
        Command::Encode(args) => crate::cli::latent::encode(&args),
        Command::Decode(args) => crate::cli::latent::decode(&args),
        Command::ExportModel(args) => crate::cli::export_model::export_model(&args),
        Command::EvalRecon(args) => crate::cli::eval_recon::eval_recon(&args),
        Command::EvalSamples(args) => crate::cli::eval_samples::eval_samples(&args),
        Command::FitLimits(args) => crate::cli::fit_limits::fit_limits(&args),
        Command::Eval(args) => crate::cli::eval::eval(&args),
        Command::Sample(args) => crate::cli::sample::sample(&args),
        Command::Render(args) => crate::cli::render::render(&args),
    }
}

/// Parses `args` (including the program name) and runs the subcommand: the tests' entry point.
pub fn run_args<I, T>(args: I) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = Cli::try_parse_from(args)?;
    let Some(command) = cli.command else {
        bail!("no subcommand given (the editor only opens from the binary)");
    };
    run(command)
}

fn load(path: &Path) -> Result<import::LoadedShape> {
    let start = Instant::now();
    let shape = import::load_shape(path)?;
    tracing::info!(path = %path.display(), secs = start.elapsed().as_secs_f32(), "loaded");
    Ok(shape)
}

/// `cns-edit convert`.
pub fn convert(args: &ConvertArgs) -> Result<()> {
    if args.output.exists() && !args.force {
        bail!(
            "{}: file exists (use --force to overwrite)",
            args.output.display()
        );
    }
    // Fail on an unsupported output format before doing any work.
    let out_ext = extension(&args.output);
    if !export::export_extensions().contains(&out_ext.as_str()) {
        bail!(
            "{}: unknown output format (supported: {})",
            args.output.display(),
            export::export_extensions().join(", ")
        );
    }
    let shape = load(&args.input)?;
    let params = TsdfParams::with_resolution(args.res);
    let progress = Progress::new("TSDF");
    let tsdf = pipeline::shape_tsdf(&shape, &params, &|stage, f| progress.set(stage, f))
        .with_context(|| format!("{}: building the TSDF failed", args.input.display()))?;
    progress.finish();
    let mesh = if args.canonical {
        pipeline::surface(&tsdf.volume)
    } else {
        pipeline::surface_in_input_frame(&tsdf)
    };
    if mesh.is_empty() {
        bail!(
            "{}: the surface is empty at {}^3 (the shape is thinner than a voxel?)",
            args.input.display(),
            args.res
        );
    }
    export::save_mesh(&mesh, &args.output, args.force)?;
    let stats = mesh.stats();
    println!(
        "wrote {} ({} vertices, {} triangles, watertight: {})",
        args.output.display(),
        stats.vertices,
        stats.triangles,
        stats.watertight
    );
    Ok(())
}

/// `cns-edit info`.
pub fn info(args: &InfoArgs) -> Result<()> {
    match load(&args.input)? {
        import::LoadedShape::Mesh(mesh) => {
            let s = mesh.stats();
            println!("file:               {}", args.input.display());
            println!("kind:               triangle mesh");
            println!("vertices:           {}", s.vertices);
            println!("triangles:          {}", s.triangles);
            println!("bounds min:         {:?}", s.bounds.0.to_array());
            println!("bounds max:         {:?}", s.bounds.1.to_array());
            println!("watertight:         {}", s.watertight);
            println!("boundary edges:     {}", s.boundary_edges);
            println!("non-manifold edges: {}", s.non_manifold_edges);
            println!("duplicate faces:    {}", s.duplicate_faces);
            println!("degenerate faces:   {}", s.degenerate_faces);
        }
        import::LoadedShape::Voxels(grid) => {
            println!("file:               {}", args.input.display());
            println!("kind:               voxel grid");
            println!("dims:               {:?}", grid.dims);
            println!("occupied voxels:    {}", grid.count());
            println!("translate:          {:?}", grid.translate.to_array());
            println!("scale:              {}", grid.scale);
        }
    }
    Ok(())
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cns-edit FILE` opens the editor on FILE; subcommands parse as before; a missing FILE is
    /// refused before a window opens.
    #[test]
    fn a_file_argument_opens_the_editor_and_subcommands_still_parse() {
        let cli = Cli::try_parse_from(["cns-edit", "chair.glb"]).expect("parses");
        assert!(cli.command.is_none());
        assert_eq!(cli.file.as_deref(), Some(Path::new("chair.glb")));
        let cli = Cli::try_parse_from(["cns-edit", "--res", "96", "chair.glb"]).expect("parses");
        assert_eq!((cli.res, cli.file.is_some()), (96, true));
        let cli = Cli::try_parse_from(["cns-edit", "info", "x.obj"]).expect("parses");
        assert!(matches!(cli.command, Some(Command::Info(_))) && cli.file.is_none());
        assert!(Cli::try_parse_from(["cns-edit", "a.obj", "b.obj"]).is_err());
        let err = crate::editor::run(
            crate::editor::DEFAULT_RESOLUTION,
            Some("/nonexistent/x.obj".into()),
        )
        .expect_err("a missing file");
        assert!(
            err.to_string().contains("/nonexistent/x.obj: no such file"),
            "{err}"
        );
    }
}
