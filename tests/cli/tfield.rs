//! `train --transient`, `render-nerf` and `eval` on a transient model, end to end on small
//! renders the real renderer makes in the test: a plane facing an arc of cameras, where the
//! direct arrival of every lit pixel is known in closed form (OPL = 2 × the range to the plane
//! along the pixel's ray), and render folders broken on purpose.

use std::fs;
use std::path::Path;

use scene2nerf::io::{read_npy, write_npy};
use serde_json::Value;

use crate::util::{fixture, run_err, run_ok, scene2nerf};

/// Writes `cams.txt`: 12 cameras of 24×24 pixels on an arc `radius` from `center`, ±30°
/// around the +z axis, `elevation` degrees up, `fov` degrees wide.
fn arc_cameras(dir: &Path, center: &str, radius: &str, elevation: &str, fov: &str) {
    run_ok(scene2nerf(dir).args(["sweep", "--center", center, "--radius", radius, "--count", "12"]).args([
        "--pattern",
        "arc",
        "--start-angle",
        "-120",
        "--end-angle",
        "-60",
        "--elevation",
        elevation,
        "--up",
        "y",
        "--fov",
        fov,
        "--width",
        "24",
        "--height",
        "24",
        "--to",
        "mitsuba-vec",
        "-o",
        "cams.txt",
    ]));
}

/// 12 cameras 2 units from the plane's centre, ±30° around its normal, 24×24 pixels.
fn plane_render(dir: &Path) {
    arc_cameras(dir, "0,0,0", "2", "10", "40");
    // 100 bins of 0.02 from OPL 3.2: the plane's returns (ranges 1.9–2.5) all fit.
    run_ok(scene2nerf(dir).arg("render").arg(fixture("mitsuba/plane/plane.xml")).args([
        "--poses",
        "cams.txt",
        "-o",
        "r",
        "--spp",
        "32",
        "--bins",
        "100",
        "--bin-width",
        "0.02",
        "--start",
        "3.2",
        // Dense cubes, so the test can read and corrupt them with the plain .npy helpers.
        "--cube-format",
        "npy",
        "--no-error-vs-time",
        "--no-progress",
    ]));
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

/// The OPL of the plane z = 0 along the ray through point (col + dx, row + dy) of a render.json
/// view's image (dx = dy = 0.5: the pixel centre), or None when the ray misses the plane's
/// [−1.5, 1.5]² square.
fn plane_opl(view: &Value, row: usize, col: usize, (dx, dy): (f64, f64)) -> Option<f64> {
    let (o, d) = view_ray(view, row as f64 + dy, col as f64 + dx);
    let t = -o[2] / d[2];
    let hit = [o[0] + t * d[0], o[1] + t * d[1]];
    (t > 0.0 && hit[0].abs() < 1.5 && hit[1].abs() < 1.5).then_some(2.0 * t)
}

/// The world ray (origin, unit direction) of a render.json view through image point (y, x),
/// in pixels from the top-left corner.
fn view_ray(view: &Value, y: f64, x: f64) -> ([f64; 3], [f64; 3]) {
    let m = |r: usize, c: usize| view["transform_matrix"][r][c].as_f64().unwrap();
    let k = |key: &str| view[key].as_f64().unwrap();
    let u = (x - k("cx")) / k("fl_x");
    let v = -(y - k("cy")) / k("fl_y");
    // NeRF camera: looks along −z; world direction = R · (u, v, −1).
    let d: Vec<f64> = (0..3).map(|r| m(r, 0) * u + m(r, 1) * v - m(r, 2)).collect();
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    ([m(0, 3), m(1, 3), m(2, 3)], [d[0] / len, d[1] / len, d[2] / len])
}

/// Train, render the held-out poses, check the direct arrival against geometry, score with
/// `eval`, and run `separate` on the field's render folder.
#[test]
fn transient_field_on_a_plane_places_every_lit_pixel_at_its_range() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    // 600 steps of 8192 samples: about half a minute on a loaded two-core machine. (300 were
    // enough with a march step of half a bin; at a quarter a ray has twice the samples, so a
    // step holds half the rays, and after 300 one dim corner pixel of the arc's last view, on a
    // part of the plane few views see, still peaked 2.5 bins before its footprint.)
    let out = run_ok(scene2nerf(dir).args([
        "train",
        "r",
        "--transient",
        "-o",
        "m.model",
        "--steps",
        "600",
        "--batch-samples",
        "8192",
        "--log-every",
        "100",
        "--quiet",
    ]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("trained 600 steps"));
    let log = fs::read_to_string(dir.join("m.model.log.csv")).unwrap();
    assert!(log.starts_with("step,seconds,loss,heldout_relative_l1"), "{log}");
    assert_eq!(log.lines().count(), 7, "{log}");

    run_ok(scene2nerf(dir).args(["render-nerf", "m.model", "--poses", "cams.txt", "-o", "nv"]));
    let rj = json(&dir.join("nv/render.json"));
    assert_eq!((rj["temporal_bins"].as_u64(), rj["start_opl"].as_f64()), (Some(100), Some(3.2)));
    let (start, width) = (3.2, 0.02);
    let (mut lit, mut within, mut in_footprint, mut near_footprint, mut worst) = (0, 0, 0, 0, 0.0f64);
    for v in (1..12).step_by(2) {
        let view = &rj["views"][v];
        let vd = dir.join("nv").join(view["dir"].as_str().unwrap());
        for f in ["steady.exr", "direct_gt.exr", "indirect_gt.exr", "view.json"] {
            assert!(vd.join(f).is_file(), "view {v}: no {f}");
        }
        let cube = read_npy(&vd.join("transient.npy")).unwrap();
        assert_eq!(cube.shape, vec![24, 24, 100]);
        let truth = read_npy(&dir.join(format!("r/view_{v:04}/transient.npy"))).unwrap();
        let totals: Vec<f32> = (0..576).map(|p| truth.data[p * 100..(p + 1) * 100].iter().sum()).collect();
        let max = totals.iter().copied().fold(0.0, f32::max);
        for (p, &total) in totals.iter().enumerate() {
            let (row, col) = (p / 24, p % 24);
            // Lit: the pixel's whole footprint (its four corners) lies on the plane's square,
            // and the truth sees it brightly.
            let Some(opl) = plane_opl(view, row, col, (0.5, 0.5)) else { continue };
            let corners: Option<Vec<f64>> = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
                .iter()
                .map(|&c| plane_opl(view, row, col, c))
                .collect();
            let Some(corners) = corners else { continue };
            if total < 0.3 * max {
                continue;
            }
            let h = &cube.data[p * 100..(p + 1) * 100];
            let peak = (0..100).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap();
            // A linear splat of a return at `opl` peaks in the bin holding it or its neighbour:
            // within one bin of the bin centre nearest to it.
            let want = (opl - start) / width - 0.5;
            let off = (peak as f64 - want).abs();
            within += (off <= 1.5) as usize;
            worst = worst.max(off);
            // The pixel integrates the plane over its footprint, whose OPL spans [lo, hi]
            // (corner to corner, up to 10 bins at the oblique image corners here: a plateau
            // whose argmax, in the truth as in the field, can sit anywhere on it). The field's
            // peak bin centre must lie on it, widened by the one bin a splat reaches; at the
            // image's edge, where fewer views see the plane, the learned surface may sit a
            // fraction of a bin off too (one pixel of 3362 was 0.2 bins beyond, after 300 steps
            // with the linear spread).
            let lo = corners.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = corners.iter().copied().fold(0.0, f64::max);
            let centre = start + (peak as f64 + 0.5) * width;
            in_footprint += (centre >= lo - width && centre <= hi + width) as usize;
            near_footprint += (centre >= lo - 1.5 * width && centre <= hi + 1.5 * width) as usize;
            lit += 1;
        }
    }
    assert!(lit > 600, "only {lit} lit pixels checked");
    // Most footprints span one to six bins; the few pixels off by more than a bin are those
    // whose footprint spans eight or more (image corners seen at the most oblique angles).
    assert!(within as f64 >= 0.97 * lit as f64, "{within} of {lit} lit pixels within one bin (worst {worst:.2})");
    assert!(
        in_footprint * 1000 >= 999 * lit,
        "{} lit pixels peak outside their footprint's OPL range",
        lit - in_footprint
    );
    assert_eq!(near_footprint, lit, "{} lit pixels peak over 1.5 bins outside their footprint", lit - near_footprint);

    let out = run_ok(scene2nerf(dir).args(["eval", "m.model", "r", "-o", "ev"]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("median histogram correlation"));
    let m = json(&dir.join("ev/metrics.json"));
    assert_eq!(m["views"].as_array().unwrap().len(), 6);
    let corr = m["mean"]["median_correlation"].as_f64().unwrap();
    let arrival = m["mean"]["arrival_error_bins"].as_f64().unwrap();
    // A brief run on a plane: the histograms' shapes already agree and the mean arrival is
    // within a bin (the peak itself is checked pixel by pixel above).
    assert!(corr > 0.8, "median correlation {corr}");
    assert!(arrival < 1.5, "arrival error {arrival} bins");
    assert!(m["mean"]["direct_psnr"].as_f64().unwrap() > 15.0);

    // The field's folder is a render folder: `separate` reads it unchanged.
    run_ok(scene2nerf(dir).args(["separate", "nv", "-o", "sep"]));
    assert!(dir.join("sep/separation.json").is_file());

    // `mesh` meshes the shared density. Precision at 1 % of the scene box's diagonal: the
    // vertices' share within that distance of the plane's square. The box is the part of the
    // plane's extent (render.json's `scene_bounds`, 3 × 3) that the training views see,
    // padded and made a cube: 2.14 a side here.
    // (After 300 steps the surface is still soft, so the mesh is the densest 0.5 % of the
    // lattice, `mesh::default_threshold`.)
    let (model, _) = scene2nerf::nerf::transient::checkpoint::load(&dir.join("m.model")).unwrap();
    let box_side = model.config.base.scene.size as f64;
    assert!((1.9..2.4).contains(&box_side), "scene box {box_side} a side, not the plane's part in view");
    run_ok(scene2nerf(dir).args(["mesh", "m.model", "-o", "m.obj", "--resolution", "48"]));
    let obj = fs::read_to_string(dir.join("m.obj")).unwrap();
    let vertices: Vec<Vec<f64>> = obj
        .lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(vertices.len() > 100, "only {} vertices", vertices.len());
    let tau = 0.01 * box_side * 3f64.sqrt();
    let near = |v: &Vec<f64>| {
        let outside = |x: f64| (x.abs() - 1.5).max(0.0);
        (outside(v[0]).powi(2) + outside(v[1]).powi(2) + v[2].powi(2)).sqrt() <= tau
    };
    let precise = vertices.iter().filter(|v| near(v)).count();
    assert!(precise as f64 >= 0.95 * vertices.len() as f64, "{precise} of {} vertices near the plane", vertices.len());
}

#[test]
fn transient_footprint_spreads_train_render_and_refuse_other_ray_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    for (mode, rays) in [("neighbours", 1), ("spread-rays", 4)] {
        let model = format!("{mode}.model");
        run_ok(scene2nerf(dir).args(["train", "r", "--transient", "-o", &model, "--footprint", mode]).args([
            "--steps",
            "300",
            "--batch-samples",
            "8192",
            "--log-every",
            "100",
            "--quiet",
        ]));
        let (m, _) = scene2nerf::nerf::transient::checkpoint::load(&dir.join(&model)).unwrap();
        assert!(m.config.footprint_spread, "{mode}");
        assert_eq!(m.config.rays_per_pixel, rays, "{mode}");
        // Novel views are render folders, and the held-out views score as the plane of the
        // default's test does after half its steps.
        let out = format!("{mode}_nv");
        run_ok(scene2nerf(dir).args(["render-nerf", &model, "--poses", "cams.txt", "-o", &out]));
        let cube = read_npy(&dir.join(&out).join("view_0001/transient.npy")).unwrap();
        assert_eq!(cube.shape, vec![24, 24, 100]);
        let ev = format!("{mode}_ev");
        run_ok(scene2nerf(dir).args(["eval", &model, "r", "-o", &ev]));
        let m = json(&dir.join(&ev).join("metrics.json"));
        let corr = m["mean"]["median_correlation"].as_f64().unwrap();
        let arrival = m["mean"]["arrival_error_bins"].as_f64().unwrap();
        assert!(corr > 0.8 && arrival < 1.5, "{mode}: median correlation {corr}, arrival error {arrival} bins");
    }
    for (mode, rays) in [("neighbours", "4"), ("spread-rays", "9"), ("spread-rays", "1")] {
        let err = run_err(
            scene2nerf(dir)
                .args(["train", "r", "--transient", "-o", "bad.model", "--steps", "5", "--footprint", mode])
                .args(["--rays-per-pixel", rays]),
        );
        assert!(err.contains(&format!("--footprint {mode}")) && err.contains(rays), "{err}");
        assert!(!dir.join("bad.model").exists());
    }
}

/// Two perpendicular diffuse planes, a floor y = 0 and a wall z = −1 meeting along the line
/// y = 0, z = −1, lit from the camera: light that bounces off one plane onto the other comes
/// back later than the direct return, no earlier than a path length geometry gives.
const CORNER_XML: &str = r#"<scene version="3.0.0">
  <integrator type="transient_path"><integer name="max_depth" value="-1"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0, 1.2, 2.2" target="0, 0.5, -0.5" up="0, 1, 0"/></transform>
    <film type="transient_hdr_film"><integer name="width" value="24"/><integer name="height" value="24"/></film>
  </sensor>
  <bsdf type="diffuse" id="grey"><rgb name="reflectance" value="0.8, 0.8, 0.8"/></bsdf>
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="-90"/></transform>
    <ref id="grey"/>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><translate x="0" y="1" z="-1"/></transform>
    <ref id="grey"/>
  </shape>
  <emitter type="point"><point name="position" x="0" y="1.2" z="2.2"/><rgb name="intensity" value="1, 1, 1"/></emitter>
</scene>
"#;

/// The first hit of a ray on the corner's floor (x, z ∈ [−1, 1] at y = 0) or wall
/// (x ∈ [−1, 1], y ∈ [0, 2] at z = −1): (distance, point, whether it is the floor).
fn corner_hit(o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3], bool)> {
    let at = |t: f64| [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let floor = (-o[1] / d[1]).max(0.0);
    let floor = Some(floor).filter(|&t| t > 0.0 && at(t)[0].abs() <= 1.0 && at(t)[2].abs() <= 1.0);
    let wall = ((-1.0 - o[2]) / d[2]).max(0.0);
    let wall = Some(wall).filter(|&t| t > 0.0 && at(t)[0].abs() <= 1.0 && (0.0..=2.0).contains(&at(t)[1]));
    match (floor, wall) {
        (Some(f), Some(w)) if w < f => Some((w, at(w), false)),
        (Some(f), _) => Some((f, at(f), true)),
        (None, Some(w)) => Some((w, at(w), false)),
        (None, None) => None,
    }
}

/// The shortest two-bounce OPL from a source at `o` to the point `p` on one plane by way of the
/// other and back to `o`: |o − p| + |p − o'| with o' the mirror image of `o` in the other plane
/// (the shortest o → q → p over q on a plane), or None when the mirror point q falls outside
/// that plane's rectangle.
fn two_bounce_opl(o: [f64; 3], p: [f64; 3], on_floor: bool) -> Option<f64> {
    let dist =
        |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let (mirror, axis, plane) =
        if on_floor { ([o[0], o[1], -2.0 - o[2]], 2, -1.0) } else { ([o[0], -o[1], o[2]], 1, 0.0) };
    let s = (plane - p[axis]) / (mirror[axis] - p[axis]);
    let q: Vec<f64> = (0..3).map(|i| p[i] + s * (mirror[i] - p[i])).collect();
    let inside = if on_floor {
        q[0].abs() <= 1.0 && (0.0..=2.0).contains(&q[1])
    } else {
        q[0].abs() <= 1.0 && q[2].abs() <= 1.0
    };
    inside.then(|| dist(o, p) + dist(p, mirror))
}

/// Train on the corner, render held-out pixels with the model itself (the render folder has no
/// time-resolved split) and check where its indirect part puts the light against geometry and
/// against the truth's indirect cube (a render minus a direct-only render of the same views).
#[test]
fn transient_field_puts_the_second_bounce_of_a_corner_in_its_indirect_part() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    fs::write(dir.join("corner.xml"), CORNER_XML).unwrap();
    arc_cameras(dir, "0,0.4,-0.4", "2.5", "25", "45");
    // 160 bins of 0.04 from OPL 3.2: direct returns at OPL 3.6–6.6, the second bounce up to
    // about 3 later, and 0.2 % of the energy past the window's end.
    let render = |out: &str, depth: &str| {
        run_ok(scene2nerf(dir).args(["render", "corner.xml", "--poses", "cams.txt", "-o", out, "--spp", "64"]).args([
            "--bins",
            "160",
            "--bin-width",
            "0.04",
            "--start",
            "3.2",
            "--max-depth",
            depth,
            "--cube-format",
            "npy",
            "--no-error-vs-time",
            "--no-progress",
        ]))
    };
    render("r", "-1");
    render("direct", "2");
    run_ok(scene2nerf(dir).args(["train", "r", "--transient", "-o", "m.model", "--steps", "300"]).args([
        "--batch-samples",
        "8192",
        "--log-every",
        "100",
        "--quiet",
    ]));
    let (model, _) = scene2nerf::nerf::transient::checkpoint::load(&dir.join("m.model")).unwrap();
    let rj = json(&dir.join("r/render.json"));
    let (start, width, bins) = (3.2, 0.04, 160);
    // Per pixel: on the floor or not, the indirect part's peak and the truth's (all − direct
    // render) relative to the shortest 2-bounce OPL, that OPL − the direct OPL (bins), the
    // indirect part's energy over the truth's, and around the direct return (its bin ± 3) the
    // indirect part's light, the truth's indirect light and all the render's light.
    struct Row {
        on_floor: bool,
        peak: f64,
        truth_peak: f64,
        delay: f64,
        share: f64,
        near: [f64; 3],
    }
    let mut rows: Vec<Row> = Vec::new();
    for v in (1..12).step_by(2) {
        let view = &rj["views"][v];
        let all = read_npy(&dir.join(format!("r/view_{v:04}/transient.npy"))).unwrap();
        let direct = read_npy(&dir.join(format!("direct/view_{v:04}/transient.npy"))).unwrap();
        let mut rays = Vec::new();
        let mut geometry = Vec::new();
        for p in 0..576 {
            let (o, d) = view_ray(view, (p / 24) as f64 + 0.5, (p % 24) as f64 + 0.5);
            let Some((t, hit, on_floor)) = corner_hit(o, d) else { continue };
            let Some(l2) = two_bounce_opl(o, hit, on_floor) else { continue };
            rays.push((o.map(|x| x as f32), d.map(|x| x as f32)));
            geometry.push((p, 2.0 * t, l2, on_floor));
        }
        let (out, _) = model.render_rays(&rays);
        for (r, &(p, opl, l2, on_floor)) in out.iter().zip(&geometry) {
            let h: Vec<f32> = r.indirect.iter().map(|v| v * model.white_level).collect();
            let all = &all.data[p * bins..(p + 1) * bins];
            let truth: Vec<f32> = (0..bins).map(|b| all[b] - direct.data[p * bins + b]).collect();
            let peak = |h: &[f32]| (0..h.len()).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap() as f64;
            let to_bin = |x: f64| (x - start) / width - 0.5;
            let share = (h.iter().sum::<f32>() / truth.iter().sum::<f32>()) as f64;
            let c = to_bin(opl).round() as usize;
            let near = c.saturating_sub(3)..(c + 4).min(bins);
            let sum = |h: &[f32]| h[near.clone()].iter().map(|&v| v as f64).sum::<f64>();
            rows.push(Row {
                on_floor,
                peak: peak(&h) - to_bin(l2),
                truth_peak: peak(&truth) - to_bin(l2),
                delay: to_bin(l2) - to_bin(opl),
                share,
                near: [sum(&h), sum(&truth), sum(all)],
            });
        }
    }
    for floor in [true, false] {
        let rows: Vec<&Row> = rows.iter().filter(|r| r.on_floor == floor).collect();
        let n = rows.len();
        let surface = if floor { "floor" } else { "wall" };
        assert!(n > 500, "only {n} pixels on the {surface}");
        let median = |f: fn(&Row) -> f64| {
            let mut v: Vec<f64> = rows.iter().map(|r| f(r)).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let early = rows.iter().filter(|r| r.peak < -0.5 * r.delay).count();
        let near = |i: usize| rows.iter().map(|r| r.near[i]).sum::<f64>();
        let (held, truth_near) = (near(0) / near(2), near(1) / near(2));
        let (model_peak, truth_peak, share) = (median(|r| r.peak), median(|r| r.truth_peak), median(|r| r.share));
        eprintln!(
            "{surface}: indirect peak − shortest 2-bounce OPL {model_peak:.1} bins (the truth's {truth_peak:.1}, \
             geometric delay {:.1}), {early} of {n} peaks nearer the direct return, energy {share:.3} of the truth's; \
             within 3 bins of the direct return it holds {held:.4} of the light, the truth's indirect light {truth_near:.4}",
            median(|r| r.delay)
        );
        // The indirect part must not hold the direct return. A field that explains a surface's
        // own return with its zero-delay kernels puts light there that the truth does not
        // have: within 3 bins of the direct return the truth's indirect light is 0.43 % / 1.28 %
        // of all the light (floor / wall). With the defaults the indirect part holds 0.20 % /
        // 0.09 % there (0.12–0.29 % / 0.07–0.17 % in every variant measured that was right
        // elsewhere), but 1.2 % / 0.9 % with the split prior at 10, which pulled the floor's
        // direct light below its return.
        assert!(
            held <= 1.5 * truth_near,
            "near the direct return the indirect part holds {held:.4} of the light, the truth {truth_near:.4}"
        );
        // Where its peak falls is a coarser sign of the same fault: at prior 10, 584–896 of 1487
        // floor peaks came at the direct return. Runs that were right by the light above put
        // 7–47 of them there (the defaults 21): a bump of a few thousandths of the return
        // outweighs the second bounce's spread-out light on a pixel, so the count is noisy at
        // that level.
        assert!(early * 10 <= n, "{early} of {n} indirect peaks nearer the direct return than the second bounce");
        // It puts the second bounce where the truth has it: after 300 steps the median peak is
        // 7.5 / 2.1 bins past the shortest two-bounce path with the defaults (2.0–7.5 / 1.8–2.1
        // in the variants above; the truth's 4.8 / 2.1, floor / wall). A scene box without room around the surfaces put it 15.6 / 13.9 bins
        // past, and the power loss 3.2 / 3.8 (in a box of the whole scene, which held 4.4 / 2.1).
        assert!(
            (model_peak - truth_peak).abs() <= 4.0,
            "median indirect peak {model_peak:.1} bins, truth {truth_peak:.1}"
        );
        // And it carries the truth's late light: 0.81 / 1.0 of it after 300 steps with the
        // defaults (0.64–0.74 / 0.90–0.94 with the Poisson deviance that fitted faint bins at their
        // mean − ε, 0.30 / 0.40 with the power loss, which fits a sparse bin below its mean;
        // in the box without room 0.145 / 0.10). Under half the smaller would be a regression.
        assert!(share > 0.35, "indirect energy {share:.3} of the truth's");
    }
}

/// A run killed part-way and resumed ends with the model an uninterrupted run writes: the same
/// parameters, occupancy grid and Adam moments byte for byte, and the same header but for the
/// wall-clock seconds it records (the one thing in the file that is not a function of seed
/// and step). With the grid carved (`--carve`) too, whose occupied flags the file carries and
/// whose free cells the resumed run marks again from the cubes, and with the opacity prior
/// fading over the run (its weight a function of the step).
#[test]
fn transient_training_killed_and_resumed_is_bit_exact() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    for carve in [false, true] {
        let args =
            |model: &str| {
                let mut cmd = scene2nerf(dir);
                // With the error map on (off by default for this field), whose per-tile errors the
                // checkpoint must carry for the resumed run to draw the same pixels.
                cmd.args(["train", "r", "--transient", "-o", model, "--steps", "40", "--batch-samples", "4096"])
                    .args(["--log-every", "10", "--checkpoint-every", "0", "--error-map-share", "0.5", "--quiet"]);
                if carve {
                    cmd.args(["--carve", "--opacity-weight", "0.5", "--opacity-fade", "0.5"]);
                }
                cmd
            };
        let (a_name, b_name) = if carve { ("ca.model", "cb.model") } else { ("a.model", "b.model") };
        run_ok(&mut args(a_name));
        // Killed (SIGKILL, no chance to clean up) as soon as its first checkpoint is on disk:
        // with a checkpoint every step, the file then holds some step between 1 and 39.
        let mut child = args(b_name).stdout(std::process::Stdio::null()).spawn().unwrap();
        let started = std::time::Instant::now();
        while !dir.join(b_name).exists() {
            assert!(started.elapsed().as_secs() < 120, "no checkpoint after two minutes");
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        child.kill().ok();
        child.wait().unwrap();
        let out = run_ok(&mut args(b_name));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains("resumed from step"), "the killed run had finished: {stdout}");
        let (a, b) = (split_model(&dir.join(a_name)), split_model(&dir.join(b_name)));
        let arrays = a.0["arrays"].to_string();
        assert!(arrays.contains("error_map"), "no error map in the model file: {arrays}");
        assert_eq!(arrays.contains("occupied"), carve, "occupied flags written exactly with --carve: {arrays}");
        assert!(a.1 == b.1, "the arrays differ after resuming (carve {carve})");
        assert_eq!(a.0, b.0, "the headers differ (seconds aside)");
    }
}

/// A model file's header (as JSON, every "seconds" field removed) and its array bytes.
fn split_model(path: &Path) -> (Value, Vec<u8>) {
    let bytes = fs::read(path).unwrap();
    let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
    let mut header: Value = serde_json::from_slice(&bytes[16..16 + len]).unwrap();
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                m.remove("seconds");
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut header);
    (header, bytes[16 + len..].to_vec())
}

/// A render folder with a NaN bin, one with a view rendered with another window, one with a cube
/// of another bin count, one without a cube: each is an error naming the view, with exit status 1
/// and no model written.
#[test]
fn transient_training_rejects_broken_render_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    let copy = |name: &str| {
        let dst = dir.join(name);
        fs::create_dir_all(&dst).unwrap();
        for entry in walk(&dir.join("r")) {
            let rel = entry.strip_prefix(dir.join("r")).unwrap();
            fs::create_dir_all(dst.join(rel).parent().unwrap()).unwrap();
            fs::copy(&entry, dst.join(rel)).unwrap();
        }
        dst
    };
    let train = |folder: &str| {
        run_err(scene2nerf(dir).args(["train", folder, "--transient", "-o", "bad.model", "--steps", "5", "--quiet"]))
    };

    let nan = copy("nan");
    let cube_path = nan.join("view_0002/transient.npy");
    let mut cube = read_npy(&cube_path).unwrap();
    cube.data[(3 * 24 + 4) * 100 + 7] = f32::NAN;
    write_npy(&cube_path, &cube.shape, &cube.data).unwrap();
    let err = train("nan");
    assert!(err.contains("view_002") && err.contains("row 3, col 4") && err.contains("bin 7"), "{err}");

    let window = copy("window");
    let vj = window.join("view_0004/view.json");
    let mut v = json(&vj);
    v["settings"]["window"]["start_opl"] = Value::from(3.0);
    fs::write(&vj, serde_json::to_string(&v).unwrap()).unwrap();
    let err = train("window");
    assert!(err.contains("view_004") && err.contains("time window"), "{err}");

    // A cube with fewer bins than render.json's window (its view.json left as it was).
    let short = copy("short");
    let cube_path = short.join("view_0006/transient.npy");
    let cube = read_npy(&cube_path).unwrap();
    let cut: Vec<f32> = cube.data.chunks_exact(100).flat_map(|h| h[..90].to_vec()).collect();
    write_npy(&cube_path, &[24, 24, 90], &cut).unwrap();
    let err = train("short");
    assert!(err.contains("view_006") && err.contains("90") && err.contains("100"), "{err}");

    // render.json's scene box (the region the field reconstructs) must be two finite corners.
    let bounds = copy("bounds");
    let rj = bounds.join("render.json");
    let mut r = json(&rj);
    let lo = r["scene_bounds"][0].clone();
    assert_eq!(lo.as_array().map(Vec::len), Some(3), "render.json records the scene's box: {}", r["scene_bounds"]);
    r["scene_bounds"] = serde_json::json!([lo, ["1e999", 1.0, 1.0]]);
    fs::write(&rj, serde_json::to_string(&r).unwrap()).unwrap();
    let err = train("bounds");
    assert!(err.contains("render.json") && err.contains("scene_bounds"), "{err}");

    let empty = copy("empty");
    fs::remove_file(empty.join("view_0005/transient.npy")).unwrap();
    let err = train("empty");
    assert!(err.contains("view_005") && err.contains("transient.npy"), "{err}");

    // Settings out of range are refused before anything is read or written.
    for (arg, says) in [
        ("--rays-per-pixel=3", "--rays-per-pixel must be 1, 4, 9 or 16"),
        ("--rays-per-pixel=25", "--rays-per-pixel must be 1, 4, 9 or 16"),
        ("--distortion-weight=NaN", "--distortion-weight must be ≥ 0"),
        ("--split-prior-weight=-1", "--split-prior-weight must be ≥ 0"),
        ("--opacity-weight=inf", "--opacity-weight must be ≥ 0"),
        ("--opacity-fade=0", "--opacity-fade must be in (0, 1]"),
        ("--opacity-fade=1.5", "--opacity-fade must be in (0, 1]"),
    ] {
        let err = run_err(scene2nerf(dir).args([
            "train",
            "r",
            "--transient",
            "-o",
            "bad.model",
            "--steps",
            "5",
            "--quiet",
            arg,
        ]));
        assert!(err.contains(says), "{arg}: {err}");
    }

    assert!(!dir.join("bad.model").exists() && !dir.join("bad.model.log.csv").exists());
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
