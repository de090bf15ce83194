//! The `with_*` methods of the parameter structs. Every public
//! `…Params`, `…Options` and `…Config` struct is `#[non_exhaustive]`, so
//! that a field can be added without breaking code outside the crate; such
//! code cannot write the struct as a literal and builds it instead from
//! `Default` (or a `new` taking what has no default) and one `with_FIELD`
//! call per field it sets, each taking the field's own type:
//! `SolveParams::default().with_tolerance(1e-9)`. The methods only set the
//! field; the struct's `validate` (where it has one) or the function it is
//! given checks the values.

/// Implements `pub fn with_FIELD(self, value: TYPE) -> Self` for each
/// `with_FIELD => FIELD: TYPE` listed.
macro_rules! with_setters {
    ($ty:ident $(<$lt:lifetime>)? { $($method:ident => $field:ident: $t:ty),* $(,)? }) => {
        impl $(<$lt>)? $ty $(<$lt>)? {
            $(
                #[doc = concat!(
                    "Sets [`", stringify!($field), "`](Self::", stringify!($field),
                    ") and returns `self`."
                )]
                #[must_use]
                pub fn $method(mut self, $field: $t) -> Self {
                    self.$field = $field;
                    self
                }
            )*
        }
    };
}
