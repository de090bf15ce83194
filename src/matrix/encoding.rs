//! The compact byte encoding of one form-factor row, used by the patch
//! cache for the rows it keeps once the matrix no longer fits its budget as
//! plain `u32` + `f32` (8 bytes a factor), and by the spill file on disk.
//!
//! Senders are sorted and mostly come in runs of consecutive patches (the
//! patches of one source triangle are numbered together), so they are
//! coded as tokens, each a LEB128 varint `gap << 1 | is_run` (gap: senders
//! skipped since the previous one) followed, for a run, by a varint
//! `length - 2`: a sender costs about a byte when isolated and almost
//! nothing inside a run. Factors are either kept exact (`f32`, 4 bytes) or
//! quantized to 16 bits ([`RowEncoding::Compact`]) on a logarithmic scale
//! under the row's largest factor: code 0 is zero, code k >= 1 stands for
//! `largest * 2^(-32 (65535 - k) / 65534)`, so every factor within 2^32 of
//! the row's largest keeps a relative error of at most 1.7e-4 (half a step
//! of 2^(32/65534)); smaller ones (at most 2^-32 of the largest) become 0
//! or the smallest code. Measured on real scenes this halves to quarters
//! the radiosity change of IEEE half floats after a power-of-two row scale
//! (relative error up to 2^-11 = 4.9e-4; see docs/accuracy.md), and decodes
//! as fast (a table of the 65536 powers). The quantization's remainder is
//! kept as one f64 per row: the ratio of the exact row sum to the
//! quantized one, applied with the row's scale, so a row's sum is the same
//! as before quantization (a closed row stays closed).
//!
//! Block layout: tag byte (0 exact, 1 compact), varint factor count; for
//! compact, the row's largest factor (`f32`) and the `f64` sum ratio
//! (little endian); the sender tokens; the factors (little endian `f32`
//! or `u16` codes).

use std::sync::OnceLock;

/// How the cache stores the rows it keeps outside the assembled matrix.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RowEncoding {
    /// Delta-coded senders and 16-bit logarithmic factors (about 2.1 to 3
    /// bytes a factor); row sums exact through a per-row ratio.
    #[default]
    Compact,
    /// Delta-coded senders and the engine's `f32` factors unchanged (about
    /// 4.2 to 5 bytes a factor).
    Exact,
}

impl RowEncoding {
    /// Bytes a factor costs in this encoding when senders are isolated but
    /// close together (gaps below 64: one token byte each), the usual worst
    /// case of real rows; runs of consecutive senders cost less. Used by
    /// memory estimates.
    pub fn bytes_per_factor_bound(self) -> f64 {
        match self {
            RowEncoding::Compact => 3.0,
            RowEncoding::Exact => 5.0,
        }
    }
}

const TAG_EXACT: u8 = 0;
const TAG_COMPACT: u8 = 1;

/// Why a block could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed encoded row: {0}")]
pub struct DecodeError(pub &'static str);

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

#[inline(always)]
fn get_varint(bytes: &[u8], pos: &mut usize) -> Result<u64, DecodeError> {
    // One byte, the usual case (gaps and runs under 64).
    if let Some(&b) = bytes.get(*pos) {
        if b < 0x80 {
            *pos += 1;
            return Ok(b as u64);
        }
    }
    let mut v = 0u64;
    let mut shift = 0;
    loop {
        let b = *bytes.get(*pos).ok_or(DecodeError("truncated varint"))?;
        *pos += 1;
        v |= ((b & 0x7f) as u64) << shift;
        if b < 0x80 {
            return Ok(v);
        }
        shift += 7;
        if shift > 63 {
            return Err(DecodeError("varint too long"));
        }
    }
}

/// Octaves under the row's largest factor that the codes span.
const OCTAVES: f64 = 32.0;
/// Codes 1..=STEPS name powers; 0 is zero.
const STEPS: f64 = 65534.0;

/// `2^(-OCTAVES (65535 - k) / STEPS)` for every code k (0 for k = 0).
fn powers() -> &'static [f32; 65536] {
    static TABLE: OnceLock<Box<[f32; 65536]>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = Box::new([0.0f32; 65536]);
        for (k, v) in t.iter_mut().enumerate().skip(1) {
            *v = (-OCTAVES * (65535 - k) as f64 / STEPS).exp2() as f32;
        }
        t
    })
}

/// The code of `x` under a row whose largest factor is `largest` (> 0).
fn log_code(x: f32, largest: f32) -> u16 {
    if x <= 0.0 {
        return 0;
    }
    let below = (largest as f64 / x as f64).log2() * STEPS / OCTAVES;
    let k = (65535.0 - below).round();
    if k < 1.0 {
        // Under the smallest code: the nearer of 0 and that code.
        let smallest = largest as f64 * powers()[1] as f64;
        return u16::from(x as f64 >= 0.5 * smallest);
    }
    k.min(65535.0) as u16
}

/// Appends the block of a row (`senders` strictly increasing, `factors`
/// finite and >= 0, as the cache checks before) to `out`.
pub fn encode_row(senders: &[u32], factors: &[f32], encoding: RowEncoding, out: &mut Vec<u8>) {
    debug_assert_eq!(senders.len(), factors.len());
    let n = senders.len();
    out.push(match encoding {
        RowEncoding::Exact => TAG_EXACT,
        RowEncoding::Compact => TAG_COMPACT,
    });
    put_varint(out, n as u64);
    let mut codes: Vec<u16> = Vec::new();
    if encoding == RowEncoding::Compact {
        let largest = factors.iter().copied().fold(0.0f32, f32::max);
        let table = powers();
        codes.reserve(n);
        let mut exact_sum = 0.0f64;
        let mut quantized_sum = 0.0f64;
        for &f in factors {
            let code = if largest > 0.0 {
                log_code(f, largest)
            } else {
                0
            };
            codes.push(code);
            exact_sum += f as f64;
            quantized_sum += (largest * table[code as usize]) as f64;
        }
        let ratio = if quantized_sum > 0.0 {
            exact_sum / quantized_sum
        } else {
            1.0
        };
        out.extend_from_slice(&largest.to_le_bytes());
        out.extend_from_slice(&ratio.to_le_bytes());
    }
    // Sender tokens.
    let mut next = 0u64; // the sender a gap of 0 would name
    let mut k = 0;
    while k < n {
        let s = senders[k] as u64;
        let gap = s - next;
        let mut run = 1;
        while k + run < n && senders[k + run] as u64 == s + run as u64 {
            run += 1;
        }
        if run >= 2 {
            put_varint(out, (gap << 1) | 1);
            put_varint(out, (run - 2) as u64);
        } else {
            put_varint(out, gap << 1);
        }
        next = s + run as u64;
        k += run;
    }
    match encoding {
        RowEncoding::Exact => {
            for &f in factors {
                out.extend_from_slice(&f.to_le_bytes());
            }
        }
        RowEncoding::Compact => {
            for &c in &codes {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
}

/// Bytes of the block [`encode_row`] makes of a row.
pub fn encoded_len(senders: &[u32], factors: &[f32], encoding: RowEncoding) -> usize {
    let mut block = Vec::new();
    encode_row(senders, factors, encoding, &mut block);
    block.len()
}

/// Decodes a block into `senders` and `factors` (cleared first) and returns
/// the factor by which the decoded row must be multiplied to have the
/// exact row's sum (1 for the exact encoding).
pub fn decode_row(
    bytes: &[u8],
    senders: &mut Vec<u32>,
    factors: &mut Vec<f32>,
) -> Result<f64, DecodeError> {
    senders.clear();
    factors.clear();
    let n = factor_count(bytes)?;
    senders.resize(n, 0);
    factors.resize(n, 0.0);
    let ratio = decode_row_into(bytes, senders, factors);
    if ratio.is_err() {
        senders.clear();
        factors.clear();
    }
    ratio
}

/// The tag, the factor count and the position after them.
#[inline]
fn header(bytes: &[u8]) -> Result<(u8, usize, usize), DecodeError> {
    let tag = *bytes.first().ok_or(DecodeError("empty block"))?;
    let mut pos = 1;
    let n = get_varint(bytes, &mut pos)? as usize;
    if n > bytes.len() {
        return Err(DecodeError("more factors than bytes"));
    }
    Ok((tag, n, pos))
}

/// The number of factors of a block, read from its header alone.
pub fn factor_count(bytes: &[u8]) -> Result<usize, DecodeError> {
    header(bytes).map(|(_, n, _)| n)
}

/// Decodes a block into `senders` and `factors`, which must be exactly
/// [`factor_count`] long, and returns the row's sum ratio as
/// [`decode_row`] does. Writes into given slices so that the rows of a
/// block can be decoded side by side into one buffer (the patch cache's
/// `read_block`); the values are those of [`decode_row`], bit for bit.
pub fn decode_row_into(
    bytes: &[u8],
    senders: &mut [u32],
    factors: &mut [f32],
) -> Result<f64, DecodeError> {
    let (tag, n, mut pos) = header(bytes)?;
    if senders.len() != n || factors.len() != n {
        return Err(DecodeError("output length is not the factor count"));
    }
    let (largest, ratio) = match tag {
        TAG_EXACT => (0.0, 1.0),
        TAG_COMPACT => {
            let head = bytes
                .get(pos..pos + 12)
                .ok_or(DecodeError("truncated header"))?;
            pos += 12;
            let largest = f32::from_le_bytes(head[0..4].try_into().expect("4 bytes"));
            let ratio = f64::from_le_bytes(head[4..12].try_into().expect("8 bytes"));
            if !ratio.is_finite() || ratio <= 0.0 || !largest.is_finite() || largest < 0.0 {
                return Err(DecodeError("bad row header"));
            }
            (largest, ratio)
        }
        _ => return Err(DecodeError("unknown tag")),
    };
    // Runs of 1 to 8 senders in random order would cost a mispredicted
    // branch per token in a loop of their length and on the token's run
    // bit: a short run's length is taken without a branch (one-byte
    // varint) and eight senders are always written (the ones past the run
    // are overwritten by the next tokens).
    let mut filled = 0usize;
    let mut next = 0u64;
    while filled < n {
        let token = get_varint(bytes, &mut pos)?;
        let start = next + (token >> 1);
        let is_run = token & 1;
        let after = bytes.get(pos).copied().unwrap_or(0x80);
        let run = if after < 0x80 {
            pos += is_run as usize;
            1 + is_run * (after as u64 + 1)
        } else if is_run == 1 {
            get_varint(bytes, &mut pos)? + 2
        } else {
            1
        };
        if run > (n - filled) as u64 || start + run > u32::MAX as u64 + 1 {
            return Err(DecodeError("sender run past the row"));
        }
        let run = run as usize;
        let first = start as u32;
        if filled + 8 <= n {
            let eight: &mut [u32; 8] = (&mut senders[filled..filled + 8])
                .try_into()
                .expect("eight senders");
            for (k, s) in eight.iter_mut().enumerate() {
                *s = first.wrapping_add(k as u32);
            }
            for k in 8..run {
                senders[filled + k] = first + k as u32;
            }
        } else {
            for (k, s) in senders[filled..filled + run].iter_mut().enumerate() {
                *s = first + k as u32;
            }
        }
        filled += run;
        next = start + run as u64;
    }
    let width = if tag == TAG_EXACT { 4 } else { 2 };
    let body = bytes
        .get(pos..)
        .filter(|b| b.len() == n * width)
        .ok_or(DecodeError("factor bytes do not match the count"))?;
    if tag == TAG_EXACT {
        for (f, c) in factors.iter_mut().zip(body.chunks_exact(4)) {
            *f = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
    } else {
        let table = powers();
        for (f, c) in factors.iter_mut().zip(body.chunks_exact(2)) {
            *f = largest * table[u16::from_le_bytes([c[0], c[1]]) as usize];
        }
    }
    Ok(ratio)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn round_trip(
        senders: &[u32],
        factors: &[f32],
        encoding: RowEncoding,
    ) -> (Vec<u32>, Vec<f32>, f64, usize) {
        let mut block = Vec::new();
        encode_row(senders, factors, encoding, &mut block);
        let (mut s, mut f) = (Vec::new(), Vec::new());
        let ratio = decode_row(&block, &mut s, &mut f).unwrap();
        (s, f, ratio, block.len())
    }

    #[test]
    fn runs_of_senders_cost_almost_nothing_and_isolated_ones_a_byte() {
        let run: Vec<u32> = (1000..2000).collect();
        let factors = vec![1e-4f32; run.len()];
        let (_, _, _, bytes) = round_trip(&run, &factors, RowEncoding::Compact);
        // 1000 factors * 2 bytes + header and one token.
        assert!(bytes <= 2000 + 20, "{bytes}");
        let spread: Vec<u32> = (0..1000).map(|k| 3 * k).collect();
        let (_, _, _, bytes) = round_trip(&spread, &factors, RowEncoding::Compact);
        assert!(bytes <= 3000 + 20, "{bytes}");
        assert!(bytes >= 3000, "{bytes}");
    }

    #[test]
    fn malformed_blocks_are_refused() {
        let mut block = Vec::new();
        encode_row(
            &[1, 2, 5],
            &[0.1, 0.2, 0.3],
            RowEncoding::Compact,
            &mut block,
        );
        let (mut s, mut f) = (Vec::new(), Vec::new());
        for cut in 0..block.len() {
            assert!(
                decode_row(&block[..cut], &mut s, &mut f).is_err(),
                "cut {cut}"
            );
        }
        let mut bad = block.clone();
        bad[0] = 7;
        assert!(decode_row(&bad, &mut s, &mut f).is_err());
    }

    fn row_strategy() -> impl Strategy<Value = (Vec<u32>, Vec<f32>)> {
        prop::collection::vec((1u32..300, 1usize..6, 1e-9f32..1.0), 0..60).prop_map(|pieces| {
            let (mut senders, mut factors) = (Vec::new(), Vec::new());
            let mut next = 0u32;
            for (gap, run, f) in pieces {
                let start = next + gap - 1;
                for k in 0..run as u32 {
                    senders.push(start + k);
                    factors.push(f / (1.0 + k as f32));
                }
                next = start + run as u32;
            }
            (senders, factors)
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn exact_rows_round_trip_bit_for_bit((senders, factors) in row_strategy()) {
            let (s, f, ratio, _) = round_trip(&senders, &factors, RowEncoding::Exact);
            prop_assert_eq!(s, senders);
            prop_assert_eq!(f, factors);
            prop_assert_eq!(ratio, 1.0);
        }

        #[test]
        fn compact_rows_keep_senders_factors_to_1_7e_4_and_the_row_sum(
            (senders, factors) in row_strategy()
        ) {
            let (s, f, ratio, _) = round_trip(&senders, &factors, RowEncoding::Compact);
            prop_assert_eq!(&s, &senders);
            let largest = factors.iter().copied().fold(0.0f32, f32::max);
            for (&q, &x) in f.iter().zip(&factors) {
                if x >= largest * 2f32.powi(-32) {
                    prop_assert!(((q - x) / x).abs() <= 1.7e-4, "{} vs {}", q, x);
                } else {
                    prop_assert!((q - x).abs() <= largest * 2f32.powi(-32));
                }
            }
            let exact: f64 = factors.iter().map(|&x| x as f64).sum();
            let kept: f64 = f.iter().map(|&x| x as f64).sum::<f64>() * ratio;
            prop_assert!((kept - exact).abs() <= 1e-12 * exact.max(1e-300), "{} vs {}", kept, exact);
        }
    }
}
