//! Enums chosen by name on the command line and recorded in the manifest
//! ([`crate::ConvForm`], [`crate::FieldForm`]): each spells its names once,
//! in its exhaustive `as_str`, and parsing searches the list of its values.

use crate::ExportError;

/// The one of `all` that `name_of` spells `s`; else an
/// [`ExportError::Unsupported`] naming `what` and listing every name.
pub(crate) fn parse<T: Copy>(
    all: &[T],
    name_of: fn(T) -> &'static str,
    what: &str,
    s: &str,
) -> Result<T, ExportError> {
    if let Some(v) = all.iter().copied().find(|&v| name_of(v) == s) {
        return Ok(v);
    }
    let names: Vec<String> = all.iter().map(|&v| format!("`{}`", name_of(v))).collect();
    let expected = match names.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => "nothing".to_string(),
    };
    Err(ExportError::Unsupported(format!(
        "{what} `{s}`: expected {expected}"
    )))
}

/// `FromStr` for an enum with `ALL` (its values) and `as_str` (its names),
/// through [`parse`]; `$what` names the kind of value in an error.
macro_rules! from_name {
    ($ty:ty, $what:literal) => {
        impl std::str::FromStr for $ty {
            type Err = $crate::ExportError;
            fn from_str(s: &str) -> Result<Self, $crate::ExportError> {
                $crate::named::parse(&Self::ALL, Self::as_str, $what, s)
            }
        }
    };
}
pub(crate) use from_name;

#[cfg(test)]
mod tests {
    use crate::{ConvForm, FieldForm};

    #[test]
    fn every_name_parses_back_and_others_list_the_names() {
        for f in ConvForm::ALL {
            assert_eq!(f.as_str().parse::<ConvForm>().unwrap(), f);
        }
        for f in FieldForm::ALL {
            assert_eq!(f.as_str().parse::<FieldForm>().unwrap(), f);
        }
        assert_eq!(
            "fft".parse::<ConvForm>().unwrap_err().to_string(),
            crate::ExportError::Unsupported(
                "conv form `fft`: expected `direct`, `winograd` or `winograd4`".into()
            )
            .to_string()
        );
        assert_eq!(
            "Naive".parse::<FieldForm>().unwrap_err().to_string(),
            crate::ExportError::Unsupported(
                "field form `Naive`: expected `naive` or `factored`".into()
            )
            .to_string()
        );
    }
}
