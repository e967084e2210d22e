//! `--set FIELD=VALUE` on any serialisable configuration (`train`'s, `ablate`'s presets).

use serde::{de::DeserializeOwned, Serialize};

/// Applies `FIELD=VALUE` overrides to the configuration's JSON form, so every field (present
/// and future) can be set without a flag of its own. VALUE is JSON; a bare word that is not
/// JSON is taken as a string (e.g. `target=one-step`). Unknown fields (`what` names the kind:
/// "field", "preset field") and ill-typed values are errors.
pub fn apply_overrides<C: Serialize + DeserializeOwned>(
    config: C,
    overrides: &[String],
    what: &str,
) -> Result<C, String> {
    if overrides.is_empty() {
        return Ok(config);
    }
    let mut value = serde_json::to_value(&config).map_err(|e| e.to_string())?;
    for item in overrides {
        let (field, raw) = item
            .split_once('=')
            .ok_or_else(|| format!("--set expects FIELD=VALUE, got `{item}`"))?;
        let fields = value
            .as_object_mut()
            .ok_or("--set: the configuration is not a JSON object")?;
        if !fields.contains_key(field) {
            let mut known: Vec<&str> = fields.keys().map(String::as_str).collect();
            known.sort_unstable();
            return Err(format!(
                "--set: unknown {what} `{field}`; known: {}",
                known.join(", ")
            ));
        }
        let parsed = serde_json::from_str(raw)
            .unwrap_or_else(|_| serde_json::Value::String(raw.to_string()));
        fields.insert(field.to_string(), parsed);
    }
    serde_json::from_value(value)
        .map_err(|e| format!("--set: a value does not fit its field's type: {e}"))
}
