//! `rrv view`: look at a scene or a computed file in a window, with the
//! 2007 viewer's keys; `--screenshot-after` draws a number of frames, saves
//! a screenshot and exits (batch mode, used by the tests under Xvfb).

use super::render::{check_png_output, PictureArgs};
use super::{Failure, Refused};
use clap::Args;
use rrv::render::viewer::{run_viewer, ViewerOptions, KEY_HELP};
use std::path::PathBuf;

/// Arguments of `rrv view`.
#[derive(Debug, Args)]
#[command(after_help = KEY_HELP)]
pub struct ViewArgs {
    #[command(flatten)]
    pub picture: PictureArgs,
    /// Window width in pixels.
    #[arg(long, default_value_t = 800, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub width: u32,
    /// Window height in pixels.
    #[arg(long, default_value_t = 600, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub height: u32,
    /// Draw FRAMES frames, save a screenshot of the window to OUT.png and
    /// exit (for scripts and tests).
    #[arg(long, num_args = 2, value_names = ["FRAMES", "OUT.png"])]
    pub screenshot_after: Option<Vec<String>>,
}

/// Runs `rrv view`.
pub fn run(args: &ViewArgs) -> Result<(), Failure> {
    let screenshot_after = match &args.screenshot_after {
        None => None,
        Some(values) => {
            let frames: u32 = values[0]
                .trim()
                .parse()
                .ok()
                .filter(|&n| n > 0)
                .ok_or_else(|| {
                    Refused(format!(
                        "--screenshot-after: FRAMES must be a whole number of at least 1, got '{}'",
                        values[0]
                    ))
                })?;
            let path = PathBuf::from(&values[1]);
            check_png_output(&path, &args.picture)?;
            Some((frames, path))
        }
    };
    let loaded = args.picture.load()?;
    let camera = args.picture.camera(&loaded, args.width, args.height)?;
    let render = args.picture.options(args.width, args.height, &loaded);
    render.validate()?;
    let options = ViewerOptions::new(args.picture.scene.display().to_string(), render, camera)
        .with_screenshot_after(screenshot_after);
    let outcome = run_viewer(&loaded.mesh, &loaded.radiosity, options)?;
    for path in &outcome.screenshots {
        eprintln!(
            "rrv: saved {} after {} frames ({}; {})",
            path.display(),
            outcome.frames,
            if outcome.screenshots_from_window {
                "copied from the window"
            } else {
                "drawn offscreen at the window's size"
            },
            outcome.adapter
        );
    }
    Ok(())
}
