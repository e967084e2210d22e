//! Range checks on configuration fields, so every trainer's `validate` rejects a bad value the
//! same way ("`field` must be `rule`, got `value`") whichever flag or `--set` override gave it.

use std::fmt::Display;

/// `Err` naming `field` unless `ok`.
pub(crate) fn require(
    ok: bool,
    field: &str,
    rule: &str,
    value: impl Display,
) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(format!("{field} must be {rule}, got {value}"))
    }
}

pub(crate) fn at_least(field: &str, value: usize, min: usize) -> Result<(), String> {
    require(value >= min, field, &format!("at least {min}"), value)
}

pub(crate) fn positive<V: Into<f64> + Display + Copy>(field: &str, value: V) -> Result<(), String> {
    let v: f64 = value.into();
    require(
        v.is_finite() && v > 0.0,
        field,
        "a finite positive number",
        value,
    )
}

pub(crate) fn non_negative<V: Into<f64> + Display + Copy>(
    field: &str,
    value: V,
) -> Result<(), String> {
    let v: f64 = value.into();
    require(
        v.is_finite() && v >= 0.0,
        field,
        "a finite non-negative number",
        value,
    )
}

/// A discount or decay: in [0, 1].
pub(crate) fn unit<V: Into<f64> + Display + Copy>(field: &str, value: V) -> Result<(), String> {
    let v: f64 = value.into();
    require((0.0..=1.0).contains(&v), field, "in [0, 1]", value)
}

/// A Polyak rate: in (0, 1], since 0 would freeze the targets.
pub(crate) fn polyak<V: Into<f64> + Display + Copy>(field: &str, value: V) -> Result<(), String> {
    let v: f64 = value.into();
    require(v > 0.0 && v <= 1.0, field, "in (0, 1]", value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_check_names_the_field_its_rule_and_the_value() {
        assert_eq!(
            at_least("hidden", 0, 1).unwrap_err(),
            "hidden must be at least 1, got 0"
        );
        assert!(at_least("context", 2, 2).is_ok());
        assert_eq!(
            positive("lr", -0.5).unwrap_err(),
            "lr must be a finite positive number, got -0.5"
        );
        for bad in [0.0, f64::NAN, f64::INFINITY] {
            assert!(positive("lr", bad).is_err(), "{bad}");
        }
        assert!(non_negative("alpha", 0.0).is_ok());
        assert!(non_negative("alpha", f64::NAN).is_err());
        assert!(non_negative("alpha", -1e-9).is_err());
        assert!(unit("discount", 1.0).is_ok() && unit("discount", 0.0).is_ok());
        assert_eq!(
            unit("discount", 1.5).unwrap_err(),
            "discount must be in [0, 1], got 1.5"
        );
        assert!(unit("discount", f64::NAN).is_err());
        assert!(polyak("tau", 1.0).is_ok());
        // An f32 field reads back as written, not widened.
        assert_eq!(
            unit("discount", 1.1_f32).unwrap_err(),
            "discount must be in [0, 1], got 1.1"
        );
        assert!(polyak("tau", 0.0).is_err() && polyak("tau", f64::NAN).is_err());
    }
}
