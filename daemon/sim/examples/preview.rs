//! Renders the default scenes under the seed pattern's slides and writes PNGs (frames and a
//! depth preview) into a folder, with timings: `cargo run -p rig-sim --example preview -- DIR`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use rig_fringe::{PatternDescription, ProjectorSize, slides};
use rig_sim::{RawFrame, Scene, SimRig};
use std::time::Instant;

/// CPU time of this process so far (user + system), seconds; 0 where /proc is not there.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let after = stat.rsplit(')').next().unwrap_or("");
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields
        .get(11..13)
        .map(|f| f.iter().filter_map(|v| v.parse::<f64>().ok()).sum())
        .unwrap_or(0.0);
    ticks / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "sim-preview".into());
    std::fs::create_dir_all(&out)?;
    let rig = SimRig::default_booth();
    let pattern = PatternDescription::default_seed(ProjectorSize {
        width: 1280,
        height: 1024,
    });
    let slides = slides(&pattern);
    let white = rig_sim::GrayF32::from_pixel(1280, 1024, image::Luma([1.0]));
    let scenes = [
        ("plane", Scene::default_plane()),
        ("sphere", Scene::default_sphere()),
        ("face", Scene::default_face()?),
        (
            "board",
            Scene::board(
                9,
                6,
                25.0,
                Scene::board_pose(
                    9,
                    6,
                    25.0,
                    600.0,
                    nalgebra::Rotation3::from_euler_angles(0.3, -0.4, 0.1),
                ),
            ),
        ),
    ];
    for (name, scene) in scenes {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let geometry = rig.trace(&scene)?;
        let (traced, trace_cpu) = (t0.elapsed(), cpu_seconds() - c0);
        let (t1, c1) = (Instant::now(), cpu_seconds());
        let structure = geometry.capture(&slides[1].image, 1);
        let (captured, capture_cpu) = (t1.elapsed(), cpu_seconds() - c1);
        let texture = geometry.capture(&slides[0].image, 2);
        let lit = geometry.capture(&white, 3);
        let gt = geometry.ground_truth();
        println!(
            "{name}: trace {:.0} ms wall / {:.0} ms CPU, capture {:.1} ms wall / {:.0} ms CPU, \
             both_see {} px, lit subsamples {}",
            traced.as_secs_f64() * 1e3,
            trace_cpu * 1e3,
            captured.as_secs_f64() * 1e3,
            capture_cpu * 1e3,
            gt.both_see_count(),
            geometry.lit_subsample_count()
        );
        if let RawFrame::Gray8(img) = &lit.raw {
            let max = img.pixels().map(|p| p.0[0]).max().unwrap_or(0);
            println!("  white slide: max {max} DN");
        }
        for (tag, frame) in [
            ("structure", &structure),
            ("texture", &texture),
            ("white", &lit),
        ] {
            if let RawFrame::Gray8(img) = &frame.raw {
                img.save(format!("{out}/{name}-{tag}.png"))?;
            }
        }
        let (lo, hi) = gt
            .depth_mm
            .iter()
            .filter(|z| z.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &z| {
                (l.min(z), h.max(z))
            });
        let depth = image::GrayImage::from_fn(gt.width, gt.height, |x, y| {
            let i = gt.index(x, y);
            let z = gt.depth_mm[i];
            let v = if z.is_finite() && gt.both_see[i] {
                (255.0 - 225.0 * (z - lo) / (hi - lo).max(1e-9)) as u8
            } else if gt.edge[i] {
                10
            } else {
                0
            };
            image::Luma([v])
        });
        depth.save(format!("{out}/{name}-depth.png"))?;
    }
    Ok(())
}
