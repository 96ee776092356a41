//! Rules for real-valued configuration keys, shared by the `validate`
//! methods of the network, plant and runtime configurations: one place says
//! what "positive" or "in (0, 1]" means and the reason every crate prints
//! when a value breaks it. Each crate keeps its own error type (the key's
//! prefix and the message around the reason are the crate's).

/// What a real-valued configuration key must hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// Not NaN and not infinite.
    Finite,
    /// Finite and > 0.
    Positive,
    /// Finite and >= 0.
    NonNegative,
    /// In (0, 1]: a fraction that must leave some authority.
    UnitOpenBelow,
    /// In [0, 1]: a fraction that may be zero.
    Unit,
}

impl Rule {
    /// Whether `v` satisfies the rule (NaN never does).
    pub fn holds(self, v: f64) -> bool {
        match self {
            Rule::Finite => v.is_finite(),
            Rule::Positive => v.is_finite() && v > 0.0,
            Rule::NonNegative => v.is_finite() && v >= 0.0,
            Rule::UnitOpenBelow => v > 0.0 && v <= 1.0,
            Rule::Unit => (0.0..=1.0).contains(&v),
        }
    }

    /// The reason printed when a value breaks the rule.
    pub fn reason(self) -> &'static str {
        match self {
            Rule::Finite => "must be finite",
            Rule::Positive => "must be finite and > 0",
            Rule::NonNegative => "must be finite and >= 0",
            Rule::UnitOpenBelow => "must be in (0, 1]",
            Rule::Unit => "must be in [0, 1]",
        }
    }
}

/// Checks each `(key, value, rule)` in order; the first value that breaks its
/// rule becomes `error(key, value, rule.reason())`. The value reaches `error`
/// in its own type, so an `f32` key prints as `f32`.
pub fn check_keys<T, E>(
    keys: &[(&'static str, T, Rule)],
    error: impl Fn(&'static str, T, &'static str) -> E,
) -> Result<(), E>
where
    T: Copy + Into<f64>,
{
    for &(key, value, rule) in keys {
        if !rule.holds(value.into()) {
            return Err(error(key, value, rule.reason()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rule_refuses_nan_and_its_boundary() {
        for rule in [
            Rule::Finite,
            Rule::Positive,
            Rule::NonNegative,
            Rule::UnitOpenBelow,
            Rule::Unit,
        ] {
            assert!(!rule.holds(f64::NAN), "{rule:?}");
        }
        assert!(!Rule::Finite.holds(f64::INFINITY));
        assert!(Rule::Finite.holds(-1.0));
        assert!(!Rule::Positive.holds(0.0));
        assert!(!Rule::Positive.holds(f64::INFINITY));
        assert!(Rule::NonNegative.holds(0.0));
        assert!(!Rule::NonNegative.holds(-0.5));
        assert!(!Rule::UnitOpenBelow.holds(0.0));
        assert!(Rule::UnitOpenBelow.holds(1.0));
        assert!(!Rule::UnitOpenBelow.holds(1.5));
        assert!(Rule::Unit.holds(0.0));
        assert!(!Rule::Unit.holds(1.0 + 1e-9));
    }

    #[test]
    fn the_first_broken_key_is_reported_with_its_own_value() {
        let keys = [
            ("a", 1.0f32, Rule::Positive),
            ("b", -1.0f32, Rule::NonNegative),
            ("c", f32::NAN, Rule::Finite),
        ];
        let e = check_keys(&keys, |k, v, r| format!("{k} = {v}: {r}")).unwrap_err();
        assert_eq!(e, "b = -1: must be finite and >= 0");
        let f32_value = [("d", 1.1f32, Rule::Unit)];
        let e = check_keys(&f32_value, |k, v, r| format!("{k} = {v}: {r}")).unwrap_err();
        assert_eq!(e, "d = 1.1: must be in [0, 1]");
        assert_eq!(
            check_keys(&keys[..1], |k, _, _| k.to_string()),
            Ok::<(), String>(())
        );
    }
}
