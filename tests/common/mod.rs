//! What several integration tests share: one GPU context per test binary,
//! with the project's skip rule (a missing adapter fails under CI and
//! skips, saying so, elsewhere), and the values the mutation fuzzes put
//! into files. Not every test binary uses every item.

use rrv::gpu::GpuContext;
use std::sync::{Arc, OnceLock};

/// One context for the whole test binary (opening a device is slow on
/// llvmpipe); `None` when there is no adapter and `CI` is unset, after
/// printing that the `what` tests are skipped. With `CI` set a missing
/// adapter panics: a GPU test that skips in CI is a failing test.
#[allow(dead_code)]
pub fn gpu_context(what: &str) -> Option<Arc<GpuContext>> {
    static CONTEXT: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CONTEXT
        .get_or_init(|| match GpuContext::new() {
            Ok(context) => {
                eprintln!("GPU adapter: {}", context.adapter_summary());
                Some(Arc::new(context))
            }
            Err(e) => {
                if std::env::var_os("CI").is_some() {
                    panic!("CI is set but no GPU adapter is available: {e}");
                }
                eprintln!("SKIPPING {what}: no GPU adapter ({e}); set CI to make this fail");
                None
            }
        })
        .clone()
}

/// Values a mutation fuzz puts where a number, a colour or a name was:
/// empty, not numbers, non-finite, out of range, wrong component counts,
/// names of things that exist, control characters, Latin-1 bytes.
#[allow(dead_code)]
pub const NASTY_VALUES: [&str; 20] = [
    "",
    "nan",
    "-inf",
    "1e309",
    "-1",
    "2",
    "5",
    "1,2",
    "1,2,3,4",
    ",,",
    "abc",
    ".9",
    " 1 , 2 , 3 ",
    "0",
    "1e-320",
    "99999999999",
    "wall",
    "self.xml",
    "\u{0}",
    "\u{ff}",
];

/// The radiosity of every patch of the computed file at `path`.
#[allow(dead_code)]
pub fn radiosity(path: &std::path::Path) -> Vec<[f64; 3]> {
    rrv::scene::load_scene(path)
        .unwrap()
        .triangles()
        .map(|t| t.material.radiosity.0)
        .collect()
}

/// A closed inward sphere (the furnace-sphere geometry) with a bright
/// material, written into `dir`: Jacobi needs a couple of thousand sweeps
/// to 1e-10, a few seconds with a snapshot after each, long enough to
/// interrupt.
#[allow(dead_code)]
pub fn bright_sphere(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("bright-sphere.xml");
    std::fs::write(
        &path,
        r#"<scene><head><objectdef name="ball">
             <globe emission="1,0.5,0.25" reflectivity=".99,.99,.99"/>
           </objectdef></head>
           <body><scale dx="-2" dy="2" dz="2"><object name="ball"/></scale></body></scene>"#,
    )
    .unwrap();
    path
}

/// An empty file `name` in `dir`, last modified an hour ago: what a run
/// killed long before leaves.
#[allow(dead_code)]
pub fn hour_old_file(dir: &std::path::Path, name: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::File::create(&path)
        .unwrap()
        .set_modified(std::time::SystemTime::now() - std::time::Duration::from_secs(3600))
        .unwrap();
    path
}
