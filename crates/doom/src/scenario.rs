//! Reading what we need from a scenario `.cfg` file.

/// The `available_buttons = { ... }` of a ViZDoom config, in order. Keys are
/// case-insensitive and may be written in snake or camel case, as the
/// engine's own parser allows; `#` starts a comment.
pub fn available_buttons(cfg: &str) -> Vec<String> {
    let text: String = cfg.lines().map(|l| l.split('#').next().unwrap_or("")).collect::<Vec<_>>().join("\n");
    let norm = |s: &str| s.to_ascii_lowercase().replace('_', "");
    let mut rest = text.as_str();
    while let Some(eq) = rest.find('=') {
        let key = rest[..eq].split_whitespace().last().unwrap_or("");
        let after = &rest[eq + 1..];
        if norm(key) == "availablebuttons" {
            let body = after.trim_start();
            if let Some(inner) = body.strip_prefix('{') {
                let end = inner.find('}').unwrap_or(inner.len());
                return inner[..end].split_whitespace().map(|b| b.to_ascii_uppercase()).collect();
            }
            return body.lines().next().unwrap_or("").split_whitespace().map(|b| b.to_ascii_uppercase()).collect();
        }
        rest = after;
    }
    Vec::new()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_braced_and_camel_case_lists() {
        let cfg =
            "# c\ndoom_skill = 5\navailable_buttons =\n  {\n MOVE_LEFT # x\n move_right\n ATTACK\n }\nmode = PLAYER";
        assert_eq!(available_buttons(cfg), vec!["MOVE_LEFT", "MOVE_RIGHT", "ATTACK"]);
        assert_eq!(available_buttons("availableButtons = { ATTACK }"), vec!["ATTACK"]);
        assert!(available_buttons("mode = PLAYER").is_empty());
    }
}
