//! Form factors: the fraction of the energy leaving one patch that arrives
//! at another. Engines produce one sparse row per receiving patch (the
//! senders it sees and their factors) behind the [`FormFactorEngine`] trait,
//! so the matrix and the solvers never know whether a row came from GPU
//! hemicubes or from the exact CPU reference.

pub mod analytic;
pub mod cpu;
pub mod gpu;
pub mod hemicube;
pub mod near_field;

use crate::mesh::{Mesh, PatchId};
use std::ops::ControlFlow;

/// One row F_i* of the form-factor matrix: for receiving patch i, the
/// patches it sees and the fraction of its hemisphere each covers.
/// Invariant, checked by [`FormFactorRow::new`] and kept by every method:
/// the senders are strictly increasing, there is one factor per sender,
/// and every factor is finite and not negative.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FormFactorRow {
    senders: Vec<u32>,
    factors: Vec<f32>,
}

/// Why [`FormFactorRow::new`] refused its parts.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RowError {
    /// There is not one factor per sender.
    #[error("a form-factor row has {senders} senders but {factors} factors")]
    Lengths {
        /// Senders given.
        senders: usize,
        /// Factors given.
        factors: usize,
    },
    /// A sender does not come after the one before it.
    #[error(
        "form-factor row senders must be strictly increasing: \
         sender {sender} at position {position} follows {previous}"
    )]
    Order {
        /// Its position in the row.
        position: usize,
        /// The sender before it.
        previous: u32,
        /// The sender out of order.
        sender: u32,
    },
    /// A factor is negative, infinite or NaN.
    #[error("the form factor of sender {sender} must be finite and not negative, got {value}")]
    Factor {
        /// The sender whose factor it is.
        sender: u32,
        /// The factor given.
        value: f32,
    },
}

/// The first way `senders` and `factors` break the row invariant.
fn check_row(senders: &[u32], factors: &[f32]) -> Result<(), RowError> {
    if senders.len() != factors.len() {
        return Err(RowError::Lengths {
            senders: senders.len(),
            factors: factors.len(),
        });
    }
    for (position, (&sender, &value)) in senders.iter().zip(factors).enumerate() {
        if position > 0 && sender <= senders[position - 1] {
            return Err(RowError::Order {
                position,
                previous: senders[position - 1],
                sender,
            });
        }
        if !(value.is_finite() && value >= 0.0) {
            return Err(RowError::Factor { sender, value });
        }
    }
    Ok(())
}

impl FormFactorRow {
    /// A row of `senders` (strictly increasing) and their `factors` (as
    /// many, each finite and not negative); the error names the first
    /// entry that breaks this.
    pub fn new(senders: Vec<u32>, factors: Vec<f32>) -> Result<FormFactorRow, RowError> {
        check_row(&senders, &factors)?;
        Ok(FormFactorRow { senders, factors })
    }

    /// A row from parts the caller built in order (engines, decoders); the
    /// invariant is checked in debug builds only.
    pub(crate) fn from_sorted(senders: Vec<u32>, factors: Vec<f32>) -> FormFactorRow {
        debug_assert_eq!(check_row(&senders, &factors), Ok(()));
        FormFactorRow { senders, factors }
    }

    /// The sending patch ids, strictly increasing.
    pub fn senders(&self) -> &[u32] {
        &self.senders
    }

    /// The factor of each sender, in the order of [`FormFactorRow::senders`].
    pub fn factors(&self) -> &[f32] {
        &self.factors
    }

    /// (sender, factor) pairs in sender order.
    pub fn iter(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.senders
            .iter()
            .copied()
            .zip(self.factors.iter().copied())
    }

    /// The senders and factors, taken apart.
    pub fn into_parts(self) -> (Vec<u32>, Vec<f32>) {
        (self.senders, self.factors)
    }

    /// Multiplies every factor by `scale(position, factor)`, which must
    /// keep it finite and not negative (checked in debug builds). Tests
    /// use it to break a matrix's symmetry on purpose.
    #[cfg(test)]
    pub(crate) fn scale_factors(&mut self, mut scale: impl FnMut(usize, f32) -> f32) {
        for (k, f) in self.factors.iter_mut().enumerate() {
            *f *= scale(k, *f);
        }
        debug_assert_eq!(check_row(&self.senders, &self.factors), Ok(()));
    }

    /// A row from (sender, factor) pairs in any order, each factor finite
    /// and not negative; pairs with the same sender are summed, zero
    /// factors dropped.
    pub(crate) fn from_pairs(mut pairs: Vec<(u32, f32)>) -> FormFactorRow {
        pairs.sort_unstable_by_key(|p| p.0);
        let mut row = FormFactorRow::default();
        for (s, f) in pairs {
            if f == 0.0 {
                continue;
            }
            if row.senders.last() == Some(&s) {
                *row.factors.last_mut().unwrap() += f;
            } else {
                row.senders.push(s);
                row.factors.push(f);
            }
        }
        debug_assert_eq!(check_row(&row.senders, &row.factors), Ok(()));
        row
    }

    /// Sum of the factors, accumulated in f64.
    pub fn sum(&self) -> f64 {
        self.factors.iter().map(|&f| f as f64).sum()
    }

    /// Number of stored factors.
    pub fn nnz(&self) -> usize {
        self.senders.len()
    }

    /// Drops the factors below `threshold` (keeping the order) and returns
    /// their sum, accumulated in f64: the mass the threshold loses.
    pub fn drop_below(&mut self, threshold: f32) -> f64 {
        let mut lost = 0.0f64;
        let mut keep = 0;
        for k in 0..self.factors.len() {
            let f = self.factors[k];
            if f < threshold {
                lost += f as f64;
            } else {
                self.senders[keep] = self.senders[k];
                self.factors[keep] = f;
                keep += 1;
            }
        }
        self.senders.truncate(keep);
        self.factors.truncate(keep);
        lost
    }

    /// Bytes the row occupies in compact storage (u32 index + f32 value).
    pub fn byte_size(&self) -> usize {
        self.senders.len() * (std::mem::size_of::<u32>() + std::mem::size_of::<f32>())
    }
}

/// Errors an engine can raise.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormFactorError {
    /// The GPU is missing, lost, out of memory or reported an error while
    /// rendering or reading back (wgpu's error is the source).
    #[error("the GPU engine failed")]
    Gpu(#[from] crate::gpu::GpuError),
    /// A parameter is out of range.
    #[error("invalid form-factor parameter: {name} must be {expected}, got {value}")]
    InvalidParameter {
        /// The parameter, as its field is named.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The range it must lie in, in words.
        expected: &'static str,
    },
    /// The CPU engine's refinement limit for partly hidden pairs is above
    /// its overall limit.
    #[error(
        "invalid form-factor parameter: cpu max_refinement_occluded ({occluded}) \
         must not exceed max_refinement ({max})"
    )]
    RefinementLimits {
        /// `max_refinement_occluded`.
        occluded: u8,
        /// `max_refinement`.
        max: u8,
    },
    /// The hemicube resolution cannot be tabulated.
    #[error("invalid form-factor parameter")]
    Hemicube(#[from] hemicube::HemicubeError),
    /// The resolution needs a taller atlas texture than the adapter allows.
    #[error(
        "invalid form-factor parameter: resolution {resolution} needs a {height}-pixel \
         tall atlas, the adapter allows {max}"
    )]
    AtlasTooTall {
        /// Pixels across the top face.
        resolution: u32,
        /// Pixels the atlas would need (three faces' heights).
        height: u64,
        /// The adapter's largest 2D texture side.
        max: u32,
    },
    /// The mesh has more patches than the hemicube's pixel ids can name.
    #[error("{patches} patches exceed the id range of the hemicube (at most {max})")]
    TooManyPatches {
        /// Patches of the mesh.
        patches: usize,
        /// The most the ids allow.
        max: u32,
    },
    /// A receiver asked for is not a patch of the mesh.
    #[error("receiving patch {patch} does not exist (the mesh has {patches} patches)")]
    NoSuchPatch {
        /// The receiver asked for.
        patch: u32,
        /// Patches of the mesh.
        patches: usize,
    },
    /// Per-patch input of an engine does not match its mesh.
    #[error("{what}: {len} for a mesh of {patches} patches")]
    PatchCountMismatch {
        /// What was given per patch.
        what: &'static str,
        /// How many were given.
        len: usize,
        /// Patches of the mesh.
        patches: usize,
    },
    /// The rows an engine derives its rows from could not be read (the
    /// averaging of rows that do not fit in memory reads the rows as
    /// computed from their cache). The source is the cache's error (a
    /// `matrix::MatrixError`, boxed as any error: `formfactor` stands
    /// below `matrix` and does not name its types).
    #[error("the rows as computed could not be read")]
    Rows(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// A row derived from the rows as computed was asked for after they
    /// were released.
    #[error("an averaged row was asked for again after the rows as computed were released")]
    RowsReleased,
    /// An engine returned a different number of rows than it was asked for.
    #[error("the form-factor engine returned {got} rows for {asked} receivers")]
    RowCount {
        /// Rows asked for.
        asked: usize,
        /// Rows returned.
        got: usize,
    },
}

/// Something that computes rows of the form-factor matrix of one mesh. An
/// engine is built for one mesh (it holds it in an `Arc` and may upload it
/// to a GPU once) and then asked for rows in batches of any size.
pub trait FormFactorEngine: Send {
    /// A short human-readable description (engine kind, adapter, resolution).
    fn describe(&self) -> String;

    /// The mesh whose rows this engine computes.
    fn mesh(&self) -> &Mesh;

    /// The near-field correction of this engine's rows, when it has one
    /// ([`near_field::NearFieldEngine`]): what it has done is read from
    /// it ([`near_field::NearField::info`]) once the rows are computed.
    fn near_field_correction(&self) -> Option<std::sync::Arc<near_field::NearField>> {
        None
    }

    /// Computes the rows of the receiving patches `receivers`, in that order.
    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError>;

    /// Computes the rows of `receivers` and hands each to `sink` as soon as
    /// it is ready, in the order asked, with its position in `receivers`.
    /// The sink returns [`ControlFlow::Break`] to stop early (the rows of
    /// work already in flight are then dropped). Unlike a loop over
    /// [`FormFactorEngine::compute_rows`], an engine that pipelines (the
    /// GPU engine renders one batch while it reduces the previous) stays
    /// pipelined over the whole list, and no more than a batch of rows is
    /// held at a time. The provided implementation asks for
    /// [`STREAM_CHUNK`] rows at a time.
    fn stream_rows(
        &mut self,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<(), FormFactorError> {
        for (c, chunk) in receivers.chunks(STREAM_CHUNK).enumerate() {
            let rows = self.compute_rows(chunk)?;
            if rows.len() != chunk.len() {
                return Err(FormFactorError::RowCount {
                    asked: chunk.len(),
                    got: rows.len(),
                });
            }
            for (k, row) in rows.into_iter().enumerate() {
                if sink(c * STREAM_CHUNK + k, row).is_break() {
                    return Ok(());
                }
            }
        }
        Ok(())
    }
}

/// Rows per [`FormFactorEngine::compute_rows`] call in the provided
/// [`FormFactorEngine::stream_rows`].
pub const STREAM_CHUNK: usize = 64;

/// The face-to-face factor F_{from,to} of two entities from per-patch rows:
/// `A_from F_from,to = sum over i in from, j in to of A_i F_ij`, with A_i the
/// exposed area of patch i ([`Mesh::exposed_area`]). `rows[i]`
/// must be the row of patch i for every patch of `from`.
pub fn entity_to_entity(
    mesh: &Mesh,
    rows: &[FormFactorRow],
    from: crate::mesh::EntityId,
    to: crate::mesh::EntityId,
) -> f64 {
    let to_range = mesh.entity_patch_ranges()[to.0 as usize].clone();
    let from_range = mesh.entity_patch_ranges()[from.0 as usize].clone();
    let mut weighted = 0.0;
    let mut area = 0.0;
    for i in from_range {
        // A patch partly inside another body sends from its exposed part
        // (its row is that part's), a hidden one not at all.
        let patch_area = mesh.exposed_area(crate::mesh::PatchId(i));
        area += patch_area;
        let row = &rows[i as usize];
        let sum: f64 = row
            .senders
            .iter()
            .zip(&row.factors)
            .filter(|(s, _)| to_range.contains(s))
            .map(|(_, &f)| f as f64)
            .sum();
        weighted += patch_area * sum;
    }
    weighted / area
}
