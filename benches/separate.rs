//! Separation methods on the Mitsuba references (fixtures/mitsuba/{plane,corner}): the error of
//! each method against the exact split (direct = Σ_t transient_direct, indirect = Σ_t all − that)
//! and its time, as a table. Run: `cargo bench --bench separate`. Timings on a shared machine are
//! pessimistic.

use std::path::Path;
use std::time::Instant;

use scene2nerf::io::{self, Image};
use scene2nerf::transient::cube::Cube;
use scene2nerf::transient::separation::{self, Detector, Method, Noise};
use scene2nerf::transient::spad::{self, SpadOptions};

fn load(scene: &str) -> (Cube, Image, Image) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba").join(scene);
    let all = io::read_npy(&root.join("transient_all.npy")).unwrap();
    let direct = io::read_npy(&root.join("transient_direct.npy")).unwrap();
    let (h, w, t) = (all.shape[0], all.shape[1], all.shape[2]);
    let sums = |a: &[f32]| -> Vec<f32> {
        a.chunks_exact(t).map(|c| c.iter().map(|&v| v as f64).sum::<f64>() as f32).collect()
    };
    let d = sums(&direct.data);
    let i: Vec<f32> = sums(&all.data).iter().zip(&d).map(|(a, d)| a - d).collect();
    let img = |data: Vec<f32>| Image { width: w, height: h, channels: 1, data };
    (Cube::from_data(h, w, t, all.data).unwrap(), img(d), img(i))
}

fn main() {
    let mut methods = vec![];
    for k in [0, 5, 10, 15] {
        methods.push((format!("peak-window K={k}"), Method::PeakWindow { after: k, before: 0 }));
    }
    methods.push(("first-return".into(), Method::FirstReturn(Detector::default())));
    for r in [1, 2, 3] {
        methods.push((
            format!("spatial-window r={r}"),
            Method::SpatialWindow { detector: Detector::default(), radius: r },
        ));
    }
    println!(
        "{:<8} {:<22} {:>9} {:>9} {:>8} {:>8} {:>9}",
        "scene", "method", "dir dB", "ind dB", "dir SSIM", "ind SSIM", "ms"
    );
    for scene in ["plane", "corner"] {
        let (cube, d, i) = load(scene);
        let steady: Vec<f32> = d.data.iter().zip(&i.data).map(|(a, b)| a + b).collect();
        let white = separation::white_level(&steady);
        for (name, m) in &methods {
            let clock = Instant::now();
            let reps = 5;
            let mut out = None;
            for _ in 0..reps {
                out = Some(separation::split_cube(m, &cube, &Noise::CLEAN));
            }
            let ms = clock.elapsed().as_secs_f64() * 1e3 / reps as f64;
            let (ed, ei) = out.unwrap();
            let (sd, si) = (separation::score(&ed, &d, white), separation::score(&ei, &i, white));
            let db = |p: Option<f64>| p.map_or("inf".to_string(), |x| format!("{x:.2}"));
            println!(
                "{:<8} {:<22} {:>9} {:>9} {:>8.4} {:>8.4} {:>9.2}",
                scene,
                name,
                db(sd.psnr),
                db(si.psnr),
                sd.ssim,
                si.ssim,
                ms
            );
        }
    }

    // The same methods on SPAD output of the corner reference: photon budget against error.
    // Counts are scaled back to radiance as `separate` does (− dark counts, ÷ gain), the noise
    // model is the sensor's, and detection is smoothed over one jitter σ (≥ 1 bin).
    println!();
    println!("{:<8} {:>9} {:<22} {:>9} {:>9} {:>9}", "photons", "jitter ps", "method", "dir dB", "ind dB", "ms");
    let (cube, d, i) = load("corner");
    let steady: Vec<f32> = d.data.iter().zip(&i.data).map(|(a, b)| a + b).collect();
    let white = separation::white_level(&steady);
    let mean_total = cube.data.iter().map(|&v| v as f64).sum::<f64>() / cube.pixels() as f64;
    for (photons, jitter_ps) in [(1e2, 0.0), (1e3, 0.0), (1e4, 0.0), (1e5, 0.0), (1e4, 50.0), (1e4, 200.0)] {
        let options = SpadOptions { photons, jitter_ps, dark_rate_hz: 1e3, seed: 1, ..Default::default() };
        let record = spad::sensor_record(&options, cube.bins, 0.03, mean_total).unwrap();
        let mut noisy = spad::simulate(&cube, &record, 0.03, 0).unwrap();
        for v in &mut noisy.data {
            *v = ((*v as f64 - record.dark_counts_per_bin) / record.gain) as f32;
        }
        let noise = Noise { counts_per_unit: record.gain, background_counts: record.dark_counts_per_bin };
        let smooth = ((record.jitter_opl / 0.03).round() as usize).max(1);
        let det = Detector { smooth_bins: smooth, ..Detector::default() };
        for (name, m) in [
            ("peak-window K=5", Method::PAPER),
            ("first-return", Method::FirstReturn(det)),
            ("spatial-window r=2", Method::SpatialWindow { detector: det, radius: 2 }),
        ] {
            let clock = Instant::now();
            let (ed, ei) = separation::split_cube(&m, &noisy, &noise);
            let ms = clock.elapsed().as_secs_f64() * 1e3;
            let (sd, si) = (separation::score(&ed, &d, white), separation::score(&ei, &i, white));
            let db = |p: Option<f64>| p.map_or("inf".to_string(), |x| format!("{x:.2}"));
            println!("{:<8} {:>9} {:<22} {:>9} {:>9} {:>9.2}", photons, jitter_ps, name, db(sd.psnr), db(si.psnr), ms);
        }
    }
}
