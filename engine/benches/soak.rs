//! Soak: many edits in a row through the engine worker (the editor's path), a quarter of them
//! cancelled at a random moment, on the shipped bench model. Every job must end (done,
//! cancelled or failed with a message) within the timeout, every result must be a valid shape
//! (finite TSDF of the document's size, a mesh whose indices are in range, a latent that
//! validates), and the resident memory after the run must stay within 10% of what it was after
//! the first edit. Prints memory and time per edit; exits non-zero when a check fails.
//!
//! `cargo bench -p cns-edit-engine --bench soak -- [--edits 200] [--res 64] [--steps 6]
//! [--cancel 0.25] [--seed 1] [--model DIR]` (a plain `main`). Each edit runs a short
//! optimisation (`--steps`): the point is the worker, its memory and its cancels, not quality.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use candle_core::Device;
use cns_edit_engine::edit::backend::{EngineBackend, EngineRequest};
use cns_edit_engine::edit::composite::CompositeMode;
use cns_edit_engine::edit::{EditConfig, EditEngine, ShapeState};
use cns_edit_engine::geometry::import::LoadedShape;
use cns_edit_engine::geometry::{pipeline, primitives};
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::ops::{Operation, Region};
use cns_edit_engine::worker::{Event, Worker};
use glam::Vec3;

/// The longest one job may take before the soak calls it stuck.
const JOB_TIMEOUT: Duration = Duration::from_secs(120);

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
}

/// Resident memory of this process (MiB), from /proc (Linux).
fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// A small deterministic generator (xorshift64*), so a soak run can be repeated.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32) / (1u64 << 24) as f32
    }

    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next()
    }
}

/// A random operation on the demo bench (its seat spans about [-0.9, 0.9] x [-0.1, 0.1]).
fn random_op(rng: &mut Rng) -> Operation {
    let c = Vec3::new(
        rng.range(-0.6, 0.6),
        rng.range(-0.2, 0.2),
        rng.range(-0.3, 0.3),
    );
    let h = Vec3::new(
        rng.range(0.1, 0.3),
        rng.range(0.1, 0.3),
        rng.range(0.1, 0.3),
    );
    let region = Region::Box {
        min: c - h,
        max: c + h,
    };
    match (rng.next() * 4.0) as usize {
        0 => Operation::Delete { region },
        1 => Operation::Copy {
            region,
            displacement: Vec3::new(rng.range(-0.3, 0.3), 0.25, 0.0),
        },
        2 => Operation::Resize {
            region,
            axis: Vec3::Y,
            factor: rng.range(0.7, 1.4),
            anchor: c,
        },
        _ => Operation::Drag {
            handle: Vec3::new(c.x, 0.05, c.z),
            target: Vec3::new(c.x, 0.05 + rng.range(0.1, 0.25), c.z),
        },
    }
}

/// What is wrong with a finished shape, if anything.
fn invalid(shape: &ShapeState, res: usize) -> Option<String> {
    if shape.volume.n != res || shape.volume.data.len() != res.pow(3) {
        return Some(format!("the TSDF is {}^3, not {res}^3", shape.volume.n));
    }
    if !shape.volume.data.iter().all(|v| v.is_finite()) {
        return Some("the TSDF has non-finite values".into());
    }
    let n = shape.mesh.positions.len();
    if shape
        .mesh
        .triangles
        .iter()
        .flatten()
        .any(|&i| i as usize >= n)
    {
        return Some("the mesh indexes past its vertices".into());
    }
    if !shape.mesh.positions.iter().all(|p| p.is_finite()) {
        return Some("the mesh has non-finite vertices".into());
    }
    shape.latent.validate().err().map(|e| e.to_string())
}

fn main() {
    cns_edit_engine::allocator::tune();
    cns_edit_engine::threads::configure();
    // Not on the pool: the engine worker below runs its jobs there, and this thread waits for
    // them (a pool worker waiting here would hold a core the jobs need).
    run()
}

fn run() {
    let args: Vec<String> = std::env::args().collect();
    let edits: usize = arg(&args, "--edits").unwrap_or(200);
    let res: usize = arg(&args, "--res").unwrap_or(64);
    let steps: usize = arg(&args, "--steps").unwrap_or(6);
    let cancel_share: f32 = arg(&args, "--cancel").unwrap_or(0.25);
    let seed: u64 = arg(&args, "--seed").unwrap_or(1);
    let model_dir: PathBuf = arg(&args, "--model").unwrap_or_else(|| {
        PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/models/bench"
        ))
    });
    let model = ShapeModel::load(&model_dir, &Device::Cpu).expect("the model loads");
    let mut config = EditConfig::default();
    config.cns.max_steps = steps;
    config.refine_steps = 2;
    let params = model.config.representation.tsdf_params(res);
    let engine = EditEngine::new(model, config).expect("engine");
    let worker = Worker::spawn(EngineBackend::new(engine), || {}).expect("worker");
    let shape = LoadedShape::Mesh(primitives::demo_bench());
    let volume = pipeline::shape_tsdf(&shape, &params, &|_, _| {})
        .expect("demo bench TSDF")
        .volume;

    // Waits for `job`'s final event (progress is skipped); `None` when it is stuck.
    let finish = |job| -> Option<Event<ShapeState>> {
        let deadline = Instant::now() + JOB_TIMEOUT;
        while Instant::now() < deadline {
            match worker.recv_timeout(Duration::from_millis(100)) {
                Some(Event::Progress { .. }) | None => continue,
                Some(event) => {
                    let id = match &event {
                        Event::Done { job, .. }
                        | Event::Cancelled { job }
                        | Event::Failed { job, .. } => *job,
                        Event::Progress { .. } => unreachable!("skipped above"),
                    };
                    if id == job {
                        return Some(event);
                    }
                }
            }
        }
        None
    };

    let job = worker
        .submit(EngineRequest::Encode(Arc::new(volume)))
        .expect("submits");
    let base = match finish(job) {
        Some(Event::Done { output, .. }) => Arc::new(output),
        other => panic!("encoding the demo bench failed: {other:?}"),
    };
    println!(
        "soak: {edits} edits at {res}^3, {steps} steps each, {:.0}% cancelled; encoded, RSS {:.0} MiB",
        cancel_share * 100.0,
        rss_mib()
    );

    let mut rng = Rng(seed.max(1));
    let (mut done, mut cancelled, mut failed) = (0usize, 0usize, 0usize);
    let mut problems = Vec::new();
    let mut times = Vec::new();
    let mut current = base.clone();
    let mut rss_first = f64::NAN;
    let start = Instant::now();
    for i in 0..edits {
        // Chain edits, back to the unedited bench every tenth edit (a shape deleted away
        // would leave nothing to edit).
        if i % 10 == 0 {
            current = base.clone();
        }
        let op = random_op(&mut rng);
        let name = op.name();
        let began = Instant::now();
        let job = worker
            .submit(EngineRequest::Edit {
                shape: current.clone(),
                ops: vec![op],
                mode: CompositeMode::default(),
                symmetry: None,
            })
            .expect("submits");
        if rng.next() < cancel_share {
            std::thread::sleep(Duration::from_millis((rng.next() * 400.0) as u64));
            worker.cancel();
        }
        match finish(job) {
            Some(Event::Done { output, .. }) => {
                done += 1;
                if let Some(why) = invalid(&output, res) {
                    problems.push(format!("edit {i} ({name}): {why}"));
                }
                current = Arc::new(output);
            }
            Some(Event::Cancelled { .. }) => cancelled += 1,
            Some(Event::Failed { error, .. }) => {
                // A random region can miss the shape: a clear refusal is a valid outcome.
                failed += 1;
                println!("  edit {i} ({name}) refused: {error}");
            }
            Some(Event::Progress { .. }) => unreachable!("finish skips progress"),
            None => {
                problems.push(format!("edit {i} ({name}): stuck for {JOB_TIMEOUT:?}"));
                break;
            }
        }
        times.push(began.elapsed().as_secs_f64());
        if i == 0 {
            rss_first = rss_mib();
        }
        if (i + 1) % 25 == 0 {
            println!(
                "  {:>4} edits: RSS {:.0} MiB, {:.2} s per edit so far",
                i + 1,
                rss_mib(),
                start.elapsed().as_secs_f64() / (i + 1) as f64
            );
        }
    }
    let rss_last = rss_mib();
    worker.shutdown();
    times.sort_by(f64::total_cmp);
    let pct = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    let growth = rss_last / rss_first - 1.0;
    println!(
        "done {done}, cancelled {cancelled}, refused {failed}; time per edit median {:.2} s, \
         p90 {:.2} s, max {:.2} s; RSS after the first edit {rss_first:.0} MiB, after \
         {} edits {rss_last:.0} MiB ({:+.1}%)",
        pct(0.5),
        pct(0.9),
        pct(1.0),
        times.len(),
        growth * 100.0
    );
    if growth > 0.10 {
        problems.push(format!(
            "memory grew {:.1}% (more than 10%)",
            growth * 100.0
        ));
    }
    if cancelled == 0 && cancel_share > 0.0 && edits >= 20 {
        problems.push("no edit was cancelled: the cancels did not take".into());
    }
    if problems.is_empty() {
        println!("soak: ok");
    } else {
        for p in &problems {
            println!("FAILED: {p}");
        }
        std::process::exit(1);
    }
}
