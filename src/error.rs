//! What kind of failure an error is: the input's (a scene, matrix or
//! snapshot file that is wrong, an option out of range) or the
//! environment's (an output that cannot be written, no GPU or a lost one,
//! out of memory). Every library error type says its kind through
//! [`HasKind`], delegating to its cause where it only wraps one, and
//! [`kind_of`] finds the kind of any error chain. The `rrv` command turns
//! the kind into its exit status in one place (2 for input, 1 for the
//! environment), so no call site chooses an exit status.

use crate::export::ExportError;
use crate::formfactor::hemicube::HemicubeError;
use crate::formfactor::{FormFactorError, RowError};
use crate::gpu::GpuError;
use crate::hierarchical::HierarchicalError;
use crate::matrix::reciprocity::ReciprocityError;
use crate::matrix::{IntoCsrError, InvalidMatrix, MatrixError};
use crate::memory::OutOfMemory;
use crate::mesh::vertex_colors::VertexColorError;
use crate::mesh::{DivideError, InvalidMesh};
use crate::pipeline::PipelineError;
use crate::render::RenderError;
use crate::scene::SceneError;
use crate::solve::SolveError;
use crate::study::PlotError;

/// Whose fault a failure is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Kind {
    /// The input or the arguments are wrong: fixing them fixes the run.
    Input,
    /// The environment failed: the disk, the GPU, the memory.
    Environment,
}

/// An error that knows its [`Kind`].
pub trait HasKind {
    /// Whose fault this error is.
    fn kind(&self) -> Kind;
}

/// The kind of the first error in `error`'s chain (itself, then its
/// sources) that is one of the library's error types; `None` when none is
/// (a bare I/O error, an error of another crate).
pub fn kind_of(error: &(dyn std::error::Error + 'static)) -> Option<Kind> {
    let mut next = Some(error);
    while let Some(e) = next {
        if let Some(kind) = library_kind(e) {
            return Some(kind);
        }
        next = e.source();
    }
    None
}

fn library_kind(e: &(dyn std::error::Error + 'static)) -> Option<Kind> {
    macro_rules! try_types {
        ($($t:ty),*) => {
            $(if let Some(e) = e.downcast_ref::<$t>() {
                return Some(e.kind());
            })*
        };
    }
    try_types!(
        PipelineError,
        HierarchicalError,
        OutOfMemory,
        SceneError,
        DivideError,
        InvalidMesh,
        MatrixError,
        InvalidMatrix,
        IntoCsrError,
        ReciprocityError,
        FormFactorError,
        HemicubeError,
        RowError,
        GpuError,
        SolveError,
        RenderError,
        ExportError,
        PlotError,
        VertexColorError
    );
    None
}

impl HasKind for SceneError {
    fn kind(&self) -> Kind {
        match self {
            SceneError::Write { .. } => Kind::Environment,
            _ => Kind::Input,
        }
    }
}

impl HasKind for InvalidMesh {
    fn kind(&self) -> Kind {
        Kind::Input
    }
}

impl HasKind for DivideError {
    fn kind(&self) -> Kind {
        match self {
            DivideError::OutOfMemory(e) => e.kind(),
            _ => Kind::Input,
        }
    }
}

impl HasKind for OutOfMemory {
    fn kind(&self) -> Kind {
        Kind::Environment
    }
}

impl HasKind for InvalidMatrix {
    fn kind(&self) -> Kind {
        match self {
            // A bug of the cache, not of anything given to it.
            InvalidMatrix::RowLost(_) => Kind::Environment,
            _ => Kind::Input,
        }
    }
}

impl HasKind for MatrixError {
    fn kind(&self) -> Kind {
        match self {
            MatrixError::Engine(e) => e.kind(),
            MatrixError::Invalid(e) => e.kind(),
            MatrixError::Write { .. }
            | MatrixError::Spill(_)
            | MatrixError::Scratch { .. }
            | MatrixError::EngineRowCount { .. } => Kind::Environment,
            _ => Kind::Input,
        }
    }
}

impl HasKind for IntoCsrError {
    fn kind(&self) -> Kind {
        match self {
            IntoCsrError::DoesNotFit(_) => Kind::Input,
            IntoCsrError::Matrix(e) => e.kind(),
        }
    }
}

impl HasKind for ReciprocityError {
    fn kind(&self) -> Kind {
        match self {
            ReciprocityError::Matrix(e) => e.kind(),
            _ => Kind::Input,
        }
    }
}

impl HasKind for FormFactorError {
    fn kind(&self) -> Kind {
        match self {
            FormFactorError::Gpu(e) => e.kind(),
            // The cache's error says whose fault it is; any other reading
            // failure is the environment's.
            FormFactorError::Rows(e) => e
                .downcast_ref::<MatrixError>()
                .map_or(Kind::Environment, HasKind::kind),
            FormFactorError::Hemicube(e) => e.kind(),
            FormFactorError::InvalidParameter { .. }
            | FormFactorError::RefinementLimits { .. }
            | FormFactorError::AtlasTooTall { .. }
            | FormFactorError::TooManyPatches { .. }
            | FormFactorError::NoSuchPatch { .. }
            | FormFactorError::PatchCountMismatch { .. } => Kind::Input,
            _ => Kind::Environment,
        }
    }
}

impl HasKind for RowError {
    fn kind(&self) -> Kind {
        Kind::Input
    }
}

impl HasKind for HemicubeError {
    fn kind(&self) -> Kind {
        Kind::Input
    }
}

impl HasKind for GpuError {
    fn kind(&self) -> Kind {
        Kind::Environment
    }
}

impl HasKind for SolveError {
    fn kind(&self) -> Kind {
        match self {
            SolveError::Matrix(e) => e.kind(),
            _ => Kind::Input,
        }
    }
}

impl HasKind for RenderError {
    fn kind(&self) -> Kind {
        match self {
            RenderError::Colors(e) => e.kind(),
            RenderError::Gpu(e) => e.kind(),
            RenderError::Window(_) | RenderError::Encode(_) | RenderError::Write { .. } => {
                Kind::Environment
            }
            _ => Kind::Input,
        }
    }
}

impl HasKind for ExportError {
    fn kind(&self) -> Kind {
        match self {
            ExportError::Colors(e) => e.kind(),
            ExportError::Io { .. } | ExportError::Json(_) => Kind::Environment,
            _ => Kind::Input,
        }
    }
}

impl HasKind for PlotError {
    fn kind(&self) -> Kind {
        match self {
            PlotError::UnknownFormat(_) => Kind::Input,
            _ => Kind::Environment,
        }
    }
}

impl HasKind for PipelineError {
    fn kind(&self) -> Kind {
        match self {
            PipelineError::Scene(e) => e.kind(),
            PipelineError::Engine(e) => e.kind(),
            PipelineError::Matrix(e) => e.kind(),
            PipelineError::Solve(e) => e.kind(),
            PipelineError::Hierarchical(e) => e.kind(),
            PipelineError::OutOfMemory(e) => e.kind(),
            PipelineError::Divide { source, .. } => source.kind(),
            // An input that does not fit the machine is the input's: a
            // larger divide fixes it.
            _ => Kind::Input,
        }
    }
}

impl HasKind for HierarchicalError {
    fn kind(&self) -> Kind {
        Kind::Input
    }
}

impl HasKind for VertexColorError {
    fn kind(&self) -> Kind {
        Kind::Input
    }
}

/// The error and its causes, joined by ": ", each said once: messages
/// often carry their cause's text already (`path: cause`), and a cause
/// already in the message is not repeated.
pub fn chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(e) = cause {
        let said = e.to_string();
        if !text.contains(&said) {
            text.push_str(": ");
            text.push_str(&said);
        }
        cause = e.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::CompactCsr;
    use std::path::PathBuf;

    fn io() -> std::io::Error {
        std::io::Error::other("disk full")
    }

    #[test]
    fn a_bare_hierarchical_error_is_the_input_and_a_wrapped_matrix_error_keeps_its_kind() {
        let bad = HierarchicalError::InvalidParameter {
            name: "epsilon",
            value: -1.0,
            expected: "positive",
        };
        assert_eq!(kind_of(&bad), Some(Kind::Input));
        // An engine's rows read from a cache that failed: the cache's
        // kind (a matrix file that cannot be read is the input's), though
        // formfactor boxes it as any error; any other cause the
        // environment's.
        let unreadable = FormFactorError::Rows(Box::new(MatrixError::Io {
            path: PathBuf::from("rows.mtx"),
            source: io(),
        }));
        assert_eq!(kind_of(&unreadable), Some(Kind::Input));
        let other = FormFactorError::Rows(Box::new(io()));
        assert_eq!(kind_of(&other), Some(Kind::Environment));
    }

    #[test]
    fn a_lost_gpu_is_the_environment_however_deep_it_is_wrapped() {
        let lost = || FormFactorError::Gpu(GpuError::MapNeverCompleted);
        // While the cache recomputes rows during a solve.
        let in_solve = PipelineError::Solve(SolveError::Matrix(MatrixError::Engine(lost())));
        assert_eq!(in_solve.kind(), Kind::Environment);
        assert_eq!(kind_of(&in_solve), Some(Kind::Environment));
        // While the engine is made.
        assert_eq!(PipelineError::Engine(lost()).kind(), Kind::Environment);
        assert_eq!(
            kind_of(&GpuError::MapNeverCompleted),
            Some(Kind::Environment)
        );
    }

    #[test]
    fn out_of_memory_is_the_environment_and_a_cut_too_large_the_input() {
        let oom = OutOfMemory {
            what: "the patches",
            bytes: 1 << 40,
        };
        assert_eq!(kind_of(&oom), Some(Kind::Environment));
        assert_eq!(
            kind_of(&DivideError::from(oom.clone())),
            Some(Kind::Environment)
        );
        let divide = PipelineError::Divide {
            path: "a.xml".into(),
            source: DivideError::from(oom.clone()),
        };
        assert_eq!(kind_of(&divide), Some(Kind::Environment));
        assert_eq!(kind_of(&PipelineError::from(oom)), Some(Kind::Environment));
        assert_eq!(kind_of(&DivideError::NotPositive(0.0)), Some(Kind::Input));
    }

    #[test]
    fn writes_are_the_environment_and_reads_the_input() {
        let path = PathBuf::from("out.xml");
        let write = SceneError::Write {
            path: path.clone(),
            source: io(),
        };
        assert_eq!(kind_of(&write), Some(Kind::Environment));
        let read = SceneError::Io {
            path: path.clone(),
            source: io(),
        };
        assert_eq!(kind_of(&read), Some(Kind::Input));
        let matrix_write = MatrixError::Write {
            path: path.clone(),
            source: io(),
        };
        assert_eq!(kind_of(&matrix_write), Some(Kind::Environment));
        let matrix_read = MatrixError::Io { path, source: io() };
        assert_eq!(kind_of(&matrix_read), Some(Kind::Input));
        let plot = PlotError::Io {
            path: "p.svg".into(),
            source: io(),
        };
        assert_eq!(kind_of(&plot), Some(Kind::Environment));
    }

    #[test]
    fn a_bad_matrix_is_the_input_and_keeps_its_reason_as_source() {
        // Row 0 ends past the factors, row 1 ends before it starts: refused,
        // not sliced.
        let err =
            CompactCsr::try_from_parts(2, vec![0, 5, 3], vec![0, 1, 0], vec![0.1; 3]).unwrap_err();
        assert_eq!(kind_of(&err), Some(Kind::Input));
        let reason = std::error::Error::source(&err).expect("the invariant is the source");
        assert_eq!(
            reason.downcast_ref::<InvalidMatrix>(),
            Some(&InvalidMatrix::DecreasingOffsets { row: 1 })
        );
    }

    #[test]
    fn an_unknown_error_has_no_kind_but_its_library_cause_decides() {
        assert_eq!(kind_of(&io()), None);
        #[derive(Debug, thiserror::Error)]
        #[error("wrapped")]
        struct Wrapper(#[source] SceneError);
        let wrapped = Wrapper(SceneError::Write {
            path: "a".into(),
            source: io(),
        });
        assert_eq!(kind_of(&wrapped), Some(Kind::Environment));
    }

    #[test]
    fn the_chain_says_each_cause_once() {
        let err = PipelineError::Engine(FormFactorError::Gpu(GpuError::MapNeverCompleted));
        assert_eq!(
            chain(&err),
            "the form-factor engine failed: the GPU engine failed: a read-back buffer's map \
             request never completed (the device was lost)"
        );
    }
}
