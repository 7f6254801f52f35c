//! What the wavelet representation alone keeps of real benches (DESIGN §5): binvox -> TSDF at
//! 64^3 -> DWT (details zeroed) -> IDWT, occupancy IoU against the TSDF's own occupancy.
//! `cargo run --release -p cns-edit-engine --example repr_limits -- ../shared/data/shapenet-bench 20`
use cns_edit_engine::geometry::{Volume, binvox, tsdf, tsdf::TsdfParams};
use cns_edit_engine::wavelet::{self, Array3, Mode, Wavelet};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .map_or("../shared/data/shapenet-bench", String::as_str);
    let count: usize = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let mut files: Vec<_> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .collect();
    files.sort();
    let mut sums = [0.0f64; 4];
    for path in files.iter().take(count) {
        let grid = binvox::read_binvox(path)?;
        let frame = tsdf::voxel_frame(&grid).ok_or("empty")?;
        let v = tsdf::tsdf_from_voxels(&grid, &frame, &TsdfParams::with_resolution(64))?;
        let mut k = 0;
        for (w, m) in [
            (Wavelet::Bior68, Mode::Periodization),
            (Wavelet::Bior68, Mode::Zero),
        ] {
            for levels in [1usize, 2] {
                let mut c = wavelet::wavedec3(&Array3::from(&v), w, m, levels)?;
                c.zero_details();
                let r = wavelet::waverec3(&c)?;
                let r = Volume::try_from(r)?;
                sums[k] += cns_edit_engine::measure::iou(&v, &r);
                k += 1;
            }
        }
    }
    let n = count.min(files.len()) as f64;
    println!(
        "bior6.8 periodization: 1 level (32^3) {:.3}, 2 levels (16^3) {:.3}",
        sums[0] / n,
        sums[1] / n
    );
    println!(
        "bior6.8 zero:          1 level {:.3}, 2 levels {:.3}",
        sums[2] / n,
        sums[3] / n
    );
    Ok(())
}
