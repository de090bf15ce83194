//! What storing form factors in 16 bits does to a solution: a scene's
//! matrix from the GPU hemicube engine (llvmpipe will do), solved with its
//! f32 rows and with the same rows quantized four ways: the patch cache's
//! compact encoding (a logarithmic u16 under the row's largest factor, the
//! row sum kept exact by a per-row ratio), the same without the ratio, and
//! IEEE half floats after a power-of-two scale per row, with and without
//! the ratio. Prints bytes a factor, the largest change of a row sum, and the
//! per-patch radiosity change (area-weighted rms, 99th percentile, max).
//!
//! Run: `cargo run --release --example quantization -- SCENE [DIVIDE]`

use half::f16;
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::matrix::encoding::{decode_row, encode_row, RowEncoding};
use rrv::matrix::{needed_rows, CacheConfig, CompactCsr, PatchCache, RowUse};
use rrv::mesh::{divide, enclosure_report, PatchId};
use rrv::scene::{load_scene, Rgb};
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::sync::Arc;

/// One way to quantize a row: (senders, factors) -> (factors, extra scale).
type Quantizer<'a> = &'a dyn Fn(&[u32], &[f32]) -> (Vec<f32>, f64);

/// A matrix with every row passed through `quantize`.
fn quantized(f: &CompactCsr, quantize: Quantizer) -> CompactCsr {
    let n = f.patch_count();
    let (offsets, columns, _) = f.parts();
    let mut values = Vec::with_capacity(f.nnz());
    let mut scales = Vec::with_capacity(n);
    for i in 0..n {
        let row = f.row_view(i);
        let (q, extra) = quantize(row.senders, row.factors);
        values.extend(q);
        scales.push(row.scale * extra);
    }
    let mut out = CompactCsr::try_from_parts(n, offsets.to_vec(), columns.to_vec(), values)
        .expect("same pattern");
    out.set_row_scales(scales).expect("positive scales");
    out
}

fn compact(senders: &[u32], factors: &[f32], with_ratio: bool) -> (Vec<f32>, f64) {
    let mut block = Vec::new();
    encode_row(senders, factors, RowEncoding::Compact, &mut block);
    let (mut s, mut q) = (Vec::new(), Vec::new());
    let ratio = decode_row(&block, &mut s, &mut q).expect("own block");
    (q, if with_ratio { ratio } else { 1.0 })
}

/// IEEE half floats after the power of two that brings the row's largest
/// factor to [2^14, 2^15) (11 significant bits), with or without the ratio.
fn scaled_f16(factors: &[f32], with_ratio: bool) -> (Vec<f32>, f64) {
    let largest = factors.iter().copied().fold(0.0f32, f32::max) as f64;
    let e = if largest > 0.0 {
        14 - largest.log2().floor() as i32
    } else {
        0
    };
    let q: Vec<f32> = factors
        .iter()
        .map(|&x| (f16::from_f64(x as f64 * 2f64.powi(e)).to_f64() * 2f64.powi(-e)) as f32)
        .collect();
    let exact: f64 = factors.iter().map(|&x| x as f64).sum();
    let kept: f64 = q.iter().map(|&x| x as f64).sum();
    let ratio = if with_ratio && kept > 0.0 {
        exact / kept
    } else {
        1.0
    };
    (q, ratio)
}

fn solve(system: &RadiositySystem, f: &CompactCsr) -> Vec<Rgb> {
    let params = SolveParams::default()
        .with_tolerance(1e-10)
        .with_max_iterations(100_000);
    GaussSeidel
        .solve_silent(system, &mut f.clone(), &params)
        .expect("the solve converges")
        .radiosity
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let Some(path) = args.get(1) else {
        eprintln!("usage: quantization SCENE [DIVIDE]");
        std::process::exit(2);
    };
    let max_area: f64 = args
        .get(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(f64::INFINITY);
    let scene = load_scene(std::path::Path::new(path))?;
    let closed = enclosure_report(&scene).is_closed();
    let mesh = Arc::new(divide(&scene, max_area)?);
    let system = RadiositySystem::from_mesh(&mesh);
    let needed = needed_rows(&system.emission, &system.reflectivity, RowUse::Gathering);
    let context = Arc::new(rrv::gpu::GpuContext::new()?);
    let engine = GpuHemicubeEngine::new(context, mesh.clone(), HemicubeParams::default())?;
    let config = CacheConfig::default()
        .with_budget_bytes(usize::MAX / 2)
        .with_close_rows(closed.then_some(1e-2));
    let cache = PatchCache::new(Box::new(engine), needed, config)?;
    let (f, _) = cache.into_csr().map_err(|e| format!("{e:?}"))?;
    let n = f.patch_count();
    let mut compact_bytes = 0usize;
    for i in 0..n {
        let r = f.row_view(i);
        let mut block = Vec::new();
        encode_row(r.senders, r.factors, RowEncoding::Compact, &mut block);
        compact_bytes += block.len();
    }
    println!(
        "{path} at divide {max_area}: {n} patches, {} factors ({:.0} a row), closed {closed}; \
         compact encoding {:.2} bytes a factor (f32 CSR: 8)",
        f.nnz(),
        f.nnz() as f64 / n as f64,
        compact_bytes as f64 / f.nnz().max(1) as f64
    );
    let b_exact = solve(&system, &f);
    let sums = f.row_sums();
    let variants: [(&str, CompactCsr); 4] = [
        (
            "log u16, row ratio (the cache's compact rows)",
            quantized(&f, &|s, x| compact(s, x, true)),
        ),
        (
            "log u16 without the ratio",
            quantized(&f, &|s, x| compact(s, x, false)),
        ),
        (
            "f16 after a power-of-two scale, row ratio",
            quantized(&f, &|_, x| scaled_f16(x, true)),
        ),
        (
            "f16 without the ratio",
            quantized(&f, &|_, x| scaled_f16(x, false)),
        ),
    ];
    println!("| encoding | max row-sum change | radiosity rms (area-weighted) | p99 | max |");
    println!("|---|---|---|---|---|");
    for (name, q) in variants {
        let sum_change = q
            .row_sums()
            .iter()
            .zip(&sums)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let b = solve(&system, &q);
        let mut changes = Vec::new();
        let (mut weighted, mut area) = (0.0, 0.0);
        for i in 0..n {
            let lum = |x: Rgb| x.0.iter().sum::<f64>();
            let reference = lum(b_exact[i]);
            if reference <= 0.0 || mesh.is_hidden(PatchId(i as u32)) {
                continue;
            }
            let d = (lum(b[i]) / reference - 1.0).abs();
            let w = mesh.exposed_area(PatchId(i as u32));
            weighted += w * d * d;
            area += w;
            changes.push(d);
        }
        changes.sort_by(f64::total_cmp);
        let p99 = changes[(changes.len() * 99 / 100).min(changes.len() - 1)];
        println!(
            "| {name} | {sum_change:.1e} | {:.2e} | {p99:.2e} | {:.2e} |",
            (weighted / area).sqrt(),
            changes.last().copied().unwrap_or(0.0)
        );
    }
    Ok(())
}
