//! `FormFactorRow::new` accepts exactly the rows that keep the invariant
//! (strictly increasing senders, one factor per sender, every factor finite
//! and not negative) and names the first entry that breaks it.

use proptest::prelude::*;
use rrv::error::{kind_of, Kind};
use rrv::formfactor::{FormFactorRow, RowError};

/// The invariant, stated independently of the library.
fn is_valid(senders: &[u32], factors: &[f32]) -> bool {
    senders.len() == factors.len()
        && senders.windows(2).all(|w| w[0] < w[1])
        && factors.iter().all(|f| f.is_finite() && *f >= 0.0)
}

/// Factors that are mostly valid, with zeros, negatives, NaN and infinities
/// mixed in.
fn factor() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => 0.0f32..1.0,
        1 => Just(0.0f32),
        1 => -1.0f32..-1e-30,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
    ]
}

/// Senders in any order (small ids, so repeats happen) or sorted and
/// unique, so that both valid and invalid rows are common.
fn senders() -> impl Strategy<Value = Vec<u32>> {
    prop_oneof![
        prop::collection::vec(0u32..12, 0..8),
        prop::collection::btree_set(0u32..1000, 0..8).prop_map(|s| s.into_iter().collect()),
    ]
}

fn row_parts() -> impl Strategy<Value = (Vec<u32>, Vec<f32>)> {
    senders().prop_flat_map(|senders| {
        let n = senders.len();
        let lengths = prop_oneof![4 => Just(n), 1 => 0..n + 2];
        (
            Just(senders),
            lengths.prop_flat_map(|len| prop::collection::vec(factor(), len)),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]
    #[test]
    fn the_constructor_accepts_exactly_the_valid_rows((senders, factors) in row_parts()) {
        let valid = is_valid(&senders, &factors);
        match FormFactorRow::new(senders.clone(), factors.clone()) {
            Ok(row) => {
                prop_assert!(valid, "accepted {senders:?} {factors:?}");
                prop_assert_eq!(row.senders(), senders.as_slice());
                prop_assert_eq!(row.factors(), factors.as_slice());
                prop_assert_eq!(row.nnz(), senders.len());
                prop_assert_eq!(row.into_parts(), (senders, factors));
            }
            Err(e) => {
                prop_assert!(!valid, "refused {senders:?} {factors:?}: {e}");
                prop_assert_eq!(kind_of(&e), Some(Kind::Input));
                let first_bad = match &e {
                    RowError::Lengths { senders: s, factors: f } => {
                        (*s, *f) == (senders.len(), factors.len())
                    }
                    RowError::Order { position, previous, sender } => {
                        senders[*position] == *sender
                            && senders[*position - 1] == *previous
                            && *previous >= *sender
                    }
                    RowError::Factor { sender, value } => {
                        let k = senders.iter().position(|s| s == sender).unwrap();
                        factors[k].to_bits() == value.to_bits() && !(value.is_finite() && *value >= 0.0)
                    }
                    other => panic!("unexpected {other:?}"),
                };
                prop_assert!(first_bad, "{e} does not describe {senders:?} {factors:?}");
            }
        }
    }
}

#[test]
fn the_messages_name_the_entry() {
    let order = FormFactorRow::new(vec![1, 4, 4], vec![0.1, 0.2, 0.3]).unwrap_err();
    assert_eq!(
        order.to_string(),
        "form-factor row senders must be strictly increasing: \
         sender 4 at position 2 follows 4"
    );
    let factor = FormFactorRow::new(vec![1, 4], vec![0.1, -0.5]).unwrap_err();
    assert_eq!(
        factor.to_string(),
        "the form factor of sender 4 must be finite and not negative, got -0.5"
    );
    let lengths = FormFactorRow::new(vec![1], vec![]).unwrap_err();
    assert_eq!(
        lengths,
        RowError::Lengths {
            senders: 1,
            factors: 0
        }
    );
    let row = FormFactorRow::new(vec![0, 7], vec![0.0, 0.25]).unwrap();
    assert_eq!(row.iter().collect::<Vec<_>>(), vec![(0, 0.0), (7, 0.25)]);
}
