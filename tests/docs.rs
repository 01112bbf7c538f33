//! The documentation cannot drift from the configuration types: every key each config
//! section accepts (read from the types themselves, through the parser's own "expected
//! one of" answer to an unknown key) is documented, and every key the docs name exists.

use gridlock::config::Config;

/// The keys a section takes, as the parser lists them when given one it does not know.
fn keys_of(section: &str) -> Vec<String> {
    let mut table: toml::Table = std::fs::read_to_string("config/default.toml")
        .unwrap()
        .parse()
        .unwrap();
    let target = match section {
        "radar" => table["radar"].as_array_mut().unwrap()[0]
            .as_table_mut()
            .unwrap(),
        "auth.station" | "auth.operator" => {
            let kind = section.trim_start_matches("auth.");
            let mut token = toml::Table::new();
            token.insert("name".into(), "t".into());
            token.insert("token".into(), "a-token-of-sixteen-chars".into());
            let auth = table
                .entry("auth")
                .or_insert(toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
            auth.insert(kind.into(), toml::Value::Array(vec![token.into()]));
            auth[kind].as_array_mut().unwrap()[0]
                .as_table_mut()
                .unwrap()
        }
        "asterix.multicast" => {
            let mut group = toml::Table::new();
            group.insert("group".into(), "239.1.1.1".into());
            group.insert("port".into(), 8600.into());
            let asterix = table
                .entry("asterix")
                .or_insert(toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
            asterix.insert("multicast".into(), toml::Value::Array(vec![group.into()]));
            asterix["multicast"].as_array_mut().unwrap()[0]
                .as_table_mut()
                .unwrap()
        }
        s => table
            .entry(s)
            .or_insert(toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .unwrap(),
    };
    target.insert("zz_not_a_key".into(), 1.into());
    let err = Config::from_toml(&toml::to_string(&table).unwrap())
        .unwrap_err()
        .to_string();
    let list = err
        .split("expected one of ")
        .nth(1)
        .unwrap_or_else(|| panic!("{section}: {err}"));
    let list = list.split('\n').next().unwrap();
    list.split(", ")
        .map(|k| k.trim().trim_matches('`').to_string())
        .filter(|k| !k.is_empty())
        .collect()
}

/// The backticked words of the doc's table rows that name `prefix` (rows of keys).
fn documented(doc: &str, prefix: &str) -> Vec<String> {
    doc.lines()
        .filter(|l| l.starts_with('|') && l.contains(prefix))
        .flat_map(|l| l.split('`').skip(1).step_by(2).map(str::to_string))
        .collect()
}

#[test]
fn every_config_key_is_documented_and_every_documented_key_exists() {
    let api = std::fs::read_to_string("docs/API.md").unwrap();
    let asterix = std::fs::read_to_string("docs/ASTERIX.md").unwrap();
    let security = std::fs::read_to_string("docs/SECURITY.md").unwrap();
    for (section, doc, named_as) in [
        ("network", &api, "network."),
        ("registration", &api, "registration."),
        ("server", &api, "server."),
        ("cluster", &api, "cluster."),
        ("atmosphere", &api, "atmosphere."),
        ("asterix", &asterix, "asterix."),
        ("asterix.multicast", &asterix, "[[asterix.multicast]]"),
        ("radar", &api, "[[radar]]"),
        ("auth", &security, "auth."),
        ("auth.station", &security, "[[auth.station]]"),
        ("auth.operator", &security, "[[auth.operator]]"),
    ] {
        let keys = keys_of(section);
        assert!(!keys.is_empty(), "{section}");
        let words = documented(doc, named_as);
        for key in &keys {
            let full = format!("{section}.{key}");
            assert!(
                words
                    .iter()
                    .any(|w| *w == full || w == key || *w == format!("[[{full}]]")),
                "config key {full} is not documented (a table row naming `{named_as}…`)"
            );
        }
        // A documented `section.key` that the types do not take is stale.
        if named_as.ends_with('.') {
            for w in words.iter().filter_map(|w| w.strip_prefix(named_as)) {
                let k = w
                    .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                    .next()
                    .unwrap();
                assert!(
                    keys.iter().any(|x| x == k),
                    "the docs name {named_as}{k}, which the config does not take"
                );
            }
        }
    }
}
