//! How a command prints its report: the JSON object with `--json` (for
//! files and scripts), otherwise one `key: value` line per figure for a
//! reader, nested objects as dotted keys.

use anyhow::Result;
use serde_json::Value;

/// Prints `report` as pretty JSON (`json`) or as `key: value` lines.
pub fn print(report: &Value, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        let mut lines = Vec::new();
        flatten("", report, &mut lines);
        for (k, v) in lines {
            println!("{k}: {v}");
        }
    }
    Ok(())
}

/// The report's leaves as (dotted key, value): a list of plain values stays
/// one line, a list of objects gets an index per element.
fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    let key = |k: &str| if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
    match v {
        Value::Object(m) => m.iter().for_each(|(k, v)| flatten(&key(k), v, out)),
        Value::Array(a) if a.iter().any(|e| e.is_object() || e.is_array()) => {
            a.iter().enumerate().for_each(|(i, e)| flatten(&format!("{prefix}[{i}]"), e, out))
        }
        Value::Array(a) => out.push((prefix.to_string(), a.iter().map(plain).collect::<Vec<_>>().join(", "))),
        _ => out.push((prefix.to_string(), plain(v))),
    }
}

/// A leaf as a reader wants it: strings without quotes.
fn plain(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::flatten;

    #[test]
    fn nested_objects_become_dotted_keys_and_lists_one_line_or_indexed() {
        let v = serde_json::json!({
            "a": 1.5, "name": "baseline", "ms": {"infer": 0.3, "train": 12},
            "seeds": [1, 2], "runs": [{"x": 1}, {"x": 2}]
        });
        let mut out = Vec::new();
        flatten("", &v, &mut out);
        let got: Vec<String> = out.iter().map(|(k, v)| format!("{k}: {v}")).collect();
        assert_eq!(
            got,
            [
                "a: 1.5",
                "ms.infer: 0.3",
                "ms.train: 12",
                "name: baseline",
                "runs[0].x: 1",
                "runs[1].x: 2",
                "seeds: 1, 2"
            ]
        );
    }
}
