//! What `rrv compute SCENE [--divide A] -o OUT.xml` does, through the
//! library: the same options (the defaults of `rrv compute`), the same
//! path ([`rrv::pipeline::compute`]: engine choice with GPU to CPU
//! fallback, reciprocity and closure, the solve, the energy balance), the
//! same radiosities written.
//!
//! Run: `cargo run --release --example compute -- SCENE OUT.xml [--divide A]`

use rrv::pipeline::{compute, Observer, Options};
use std::path::PathBuf;

/// Prints the pipeline's notices (which engine, a fallback) as `rrv` does.
struct Say;

impl Observer for Say {
    fn notice(&mut self, line: &str) {
        eprintln!("{line}");
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: compute SCENE OUT.xml [--divide A]";
    let (scene, out) = match &args[..] {
        [scene, out, ..] => (PathBuf::from(scene), PathBuf::from(out)),
        _ => return Err(usage.into()),
    };
    let mut options = Options::default();
    match &args[2..] {
        [] => {}
        [flag, area] if flag == "--divide" => options.divide = Some(area.parse()?),
        _ => return Err(usage.into()),
    }
    let report = compute(&scene, &options, &mut Say)?;
    report.write(&out)?;
    let info = &report.solution.info;
    let balance = &report.balance;
    let c = balance.brightest_channel();
    println!(
        "{} patches, {} iterations of {}, residual {:.2e}, energy difference {:.2}%",
        report.prepared.mesh.patch_count(),
        info.iterations,
        info.method,
        info.residual,
        100.0 * balance.relative_error(c)
    );
    println!("written {}", out.display());
    Ok(())
}
