//! Quantities written for people: byte counts with binary units, for
//! messages and summaries of every layer (a leaf, so that a message of
//! the hierarchy or the cache does not depend on the pipeline).

/// A byte count with a binary unit ("512 B", "1.5 GiB").
pub fn human_bytes(bytes: impl Into<f64>) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut value = bytes.into();
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{value:.0} {}", UNITS[unit])
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}
