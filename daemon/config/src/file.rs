//! Reading a configuration file, for every process the same way.
//!
//! A file may be `based_on` another (its path relative to the file): the other file is read
//! first and this one's keys replace its keys, table by table (an array, including an array
//! of tables, is replaced whole). On top come the command line's overrides, `--set
//! key=value` (`key` dotted, `name[i]` for an array element; `value` a TOML value, or else
//! taken as a string). The result is deserialized into the process's typed configuration,
//! which refuses unknown keys; every error names the file (or the override), the line and
//! the key, so a typo is never silently ignored next to a moving arm.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// The key of a file that names the file it is based on.
pub const BASED_ON: &str = "based_on";

/// Errors reading or checking a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("cannot read {path:?}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Not TOML at all.
    #[error("{path:?}: line {line}: {message}")]
    Syntax {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A key that is unknown, of the wrong type, missing, or out of range.
    #[error("{origin}{}: key `{key}`: {problem}", line_text(*.line))]
    Key {
        origin: Origin,
        line: Option<usize>,
        key: String,
        problem: String,
    },
    #[error("--set {text:?}: {problem}")]
    Override { text: String, problem: String },
    #[error("{path:?}: `based_on` {problem}")]
    BasedOn { path: PathBuf, problem: String },
}

fn line_text(line: Option<usize>) -> String {
    line.map(|line| format!(": line {line}"))
        .unwrap_or_default()
}

/// Where a value came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File(PathBuf),
    /// `--set` (the whole argument).
    Override(String),
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::File(path) => write!(f, "{path:?}"),
            Self::Override(text) => write!(f, "--set {text:?}"),
        }
    }
}

impl ConfigFileError {
    /// A value of the file at `path` that parsed but is not acceptable (no line known).
    pub fn invalid(path: &Path, key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::Key {
            origin: Origin::File(path.to_owned()),
            line: None,
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// What is wrong with an iceoryx2 service namespace (it prefixes every service name), if
/// anything: it must be non-empty and without whitespace.
pub fn namespace_problem(namespace: &str) -> Option<String> {
    (namespace.is_empty() || namespace.contains(char::is_whitespace))
        .then(|| "must be non-empty without spaces".to_owned())
}

/// One `--set key=value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// As given, for errors.
    pub text: String,
    pub key: String,
    pub value: toml::Value,
}

impl std::str::FromStr for Override {
    type Err = ConfigFileError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let problem = |problem: &str| ConfigFileError::Override {
            text: text.to_owned(),
            problem: problem.to_owned(),
        };
        let (key, value) = text
            .split_once('=')
            .ok_or_else(|| problem("expected key=value"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|segment| segment.trim().is_empty()) {
            return Err(problem("the key is empty or has an empty segment"));
        }
        let value = value.trim();
        let value = format!("v = {value}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut table| table.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        Ok(Self {
            text: text.to_owned(),
            key: key.to_owned(),
            value,
        })
    }
}

impl Override {
    /// `key=value` with a value already typed.
    pub fn new(key: &str, value: impl Into<toml::Value>) -> Self {
        let value = value.into();
        Self {
            text: format!("{key}={value}"),
            key: key.to_owned(),
            value,
        }
    }

    /// This override with `prefix.` taken off its key, if it has that prefix (`cell.bus.x`
    /// is `bus.x` of the cell).
    pub fn strip_prefix(&self, prefix: &str) -> Option<Self> {
        let key = self.key.strip_prefix(prefix)?.strip_prefix('.')?;
        Some(Self {
            text: self.text.clone(),
            key: key.to_owned(),
            value: self.value.clone(),
        })
    }
}

/// One layer of a configuration: a file, or the overrides.
#[derive(Debug, Clone)]
struct Layer {
    origin: Origin,
    /// Line of every key path the layer sets (`a.b[2].c`).
    lines: HashMap<String, usize>,
}

/// A configuration as read: its layers merged, and where each key came from.
#[derive(Debug, Clone)]
pub struct Document {
    /// The file asked for (the top file layer).
    path: PathBuf,
    table: toml::Table,
    /// Topmost first: the overrides, the file, what it is based on, ...
    layers: Vec<Layer>,
}

impl Document {
    /// Reads `path` (and what it is `based_on`), then applies `overrides`. String values at
    /// `path_keys` (dotted) are paths relative to the file that sets them: they are resolved
    /// against its folder.
    pub fn read(
        path: &Path,
        overrides: &[Override],
        path_keys: &[&str],
    ) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path, overrides, path_keys)
    }

    /// As [`Document::read`], with the top file's text given (`path` names it and anchors
    /// its relative paths).
    pub fn parse(
        text: &str,
        path: &Path,
        overrides: &[Override],
        path_keys: &[&str],
    ) -> Result<Self, ConfigFileError> {
        let mut files = Vec::new();
        let mut next = Some((path.to_owned(), text.to_owned()));
        while let Some((path, text)) = next.take() {
            if files
                .iter()
                .any(|(seen, _, _): &(PathBuf, _, _)| *seen == path)
            {
                return Err(ConfigFileError::BasedOn {
                    path,
                    problem: "leads back to this file".into(),
                });
            }
            let (mut table, lines) = parse_layer(&text, &path)?;
            resolve_paths(&mut table, &path, path_keys);
            if let Some(base) = table.remove(BASED_ON) {
                let base = base.as_str().ok_or_else(|| ConfigFileError::BasedOn {
                    path: path.clone(),
                    problem: "must be a file name".into(),
                })?;
                let base = folder(&path).join(base);
                let text =
                    std::fs::read_to_string(&base).map_err(|source| ConfigFileError::Read {
                        path: base.clone(),
                        source,
                    })?;
                next = Some((base, text));
            }
            files.push((path, table, lines));
        }
        // Merge from the bottom (the first base) up.
        let mut table = toml::Table::new();
        let mut layers = Vec::new();
        for (path, layer, lines) in files.into_iter().rev() {
            merge(&mut table, layer);
            layers.insert(
                0,
                Layer {
                    origin: Origin::File(path),
                    lines,
                },
            );
        }
        for item in overrides {
            set(&mut table, &item.key, item.value.clone()).map_err(|problem| {
                ConfigFileError::Override {
                    text: item.text.clone(),
                    problem,
                }
            })?;
            let mut lines = HashMap::new();
            lines.insert(normalise(&item.key), 0);
            layers.insert(
                0,
                Layer {
                    origin: Origin::Override(item.text.clone()),
                    lines,
                },
            );
        }
        Ok(Self {
            path: path.to_owned(),
            table,
            layers,
        })
    }

    /// The file asked for.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The whole document as `T`; an error names where the offending key was set.
    pub fn deserialize<T: DeserializeOwned>(&self) -> Result<T, ConfigFileError> {
        self.deserialize_value(toml::Value::Table(self.table.clone()), "")
    }

    fn deserialize_value<T: DeserializeOwned>(
        &self,
        value: toml::Value,
        prefix: &str,
    ) -> Result<T, ConfigFileError> {
        serde_path_to_error::deserialize(value).map_err(|error| {
            let path = error.path().to_string();
            let key = match (prefix.is_empty(), path.as_str()) {
                (true, _) => path.clone(),
                (false, ".") => prefix.to_owned(),
                (false, _) => format!("{prefix}.{path}"),
            };
            let key = if key == "." { String::new() } else { key };
            self.invalid(&key, error.into_inner().message().to_owned())
        })
    }

    /// Checks a process's `[service]` keys: `namespace` (it prefixes every iceoryx2 service
    /// name) and `node_name`.
    pub fn check_service(&self, namespace: &str, node_name: &str) -> Result<(), ConfigFileError> {
        if let Some(problem) = namespace_problem(namespace) {
            return Err(self.invalid("service.namespace", problem));
        }
        if node_name.is_empty() {
            return Err(self.invalid("service.node_name", "must not be empty"));
        }
        Ok(())
    }

    /// A value at `key` that deserialized but is not acceptable: the error names the layer
    /// that set it (or, for a key not set anywhere, the file), and the line.
    pub fn invalid(&self, key: &str, problem: impl Into<String>) -> ConfigFileError {
        let (origin, line) = self.locate(key);
        ConfigFileError::Key {
            origin,
            line,
            key: key.to_owned(),
            problem: problem.into(),
        }
    }

    /// Which layer set `key` and on which line: the topmost layer that sets it, else the
    /// topmost that sets its nearest enclosing table, else the file itself.
    pub fn locate(&self, key: &str) -> (Origin, Option<usize>) {
        let key = normalise(key);
        let mut prefix = key.as_str();
        loop {
            for layer in &self.layers {
                if let Some(line) = layer.lines.get(prefix) {
                    let line = (*line > 0).then_some(*line);
                    return (layer.origin.clone(), line);
                }
            }
            match prefix.rfind(['.', '[']) {
                Some(end) => prefix = &prefix[..end],
                None => break,
            }
        }
        (Origin::File(self.path.clone()), None)
    }
}

fn folder(path: &Path) -> &Path {
    path.parent().unwrap_or_else(|| Path::new(""))
}

/// `a.b.0` and `a.b[0]` alike, as serde_path_to_error writes them: `a.b[0]`.
fn normalise(key: &str) -> String {
    let mut out = String::new();
    for segment in key.split('.') {
        if !out.is_empty() {
            if segment.chars().all(|c| c.is_ascii_digit()) {
                out.push_str(&format!("[{segment}]"));
                continue;
            }
            out.push('.');
        }
        out.push_str(segment);
    }
    out
}

/// Parses one file, with the line of every key path it sets.
fn parse_layer(
    text: &str,
    path: &Path,
) -> Result<(toml::Table, HashMap<String, usize>), ConfigFileError> {
    let syntax = |error: toml::de::Error| ConfigFileError::Syntax {
        path: path.to_owned(),
        line: error.span().map_or(0, |span| line_of(text, span.start)),
        message: error.message().to_owned(),
    };
    let table: toml::Table = text.parse().map_err(syntax)?;
    let spanned = toml::de::DeTable::parse(text).map_err(syntax)?;
    let mut lines = HashMap::new();
    record_table(spanned.get_ref(), "", text, &mut lines);
    Ok((table, lines))
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

fn record_table(
    table: &toml::de::DeTable<'_>,
    prefix: &str,
    text: &str,
    lines: &mut HashMap<String, usize>,
) {
    for (key, value) in table {
        let path = if prefix.is_empty() {
            key.get_ref().to_string()
        } else {
            format!("{prefix}.{}", key.get_ref())
        };
        lines
            .entry(path.clone())
            .or_insert_with(|| line_of(text, key.span().start));
        record_value(value.get_ref(), &path, text, lines);
    }
}

fn record_value(
    value: &toml::de::DeValue<'_>,
    path: &str,
    text: &str,
    lines: &mut HashMap<String, usize>,
) {
    match value {
        toml::de::DeValue::Table(table) => record_table(table, path, text, lines),
        toml::de::DeValue::Array(items) => {
            for (index, item) in items.iter().enumerate() {
                let path = format!("{path}[{index}]");
                lines.insert(path.clone(), line_of(text, item.span().start));
                record_value(item.get_ref(), &path, text, lines);
            }
        }
        _ => {}
    }
}

/// String values at `keys` made relative to `file`'s folder.
fn resolve_paths(table: &mut toml::Table, file: &Path, keys: &[&str]) {
    for key in keys {
        let mut segments = key.split('.').peekable();
        let mut at = &mut *table;
        while let Some(segment) = segments.next() {
            if segments.peek().is_none() {
                if let Some(toml::Value::String(value)) = at.get_mut(segment) {
                    *value = folder(file).join(&*value).to_string_lossy().into_owned();
                }
                break;
            }
            match at.get_mut(segment).and_then(|v| v.as_table_mut()) {
                Some(inner) => at = inner,
                None => break,
            }
        }
    }
}

/// `top` over `base`: tables merge key by key, everything else is replaced.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(below)), toml::Value::Table(above)) => merge(below, above),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Sets the dotted `key` (segments `name` or `name[i]`) of `table`, creating missing tables.
fn set(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let segments: Vec<&str> = key.split('.').collect();
    let mut at = table;
    for (i, segment) in segments.iter().enumerate() {
        let last = i + 1 == segments.len();
        let (name, index) = match segment.split_once('[') {
            Some((name, rest)) => {
                let index = rest
                    .strip_suffix(']')
                    .and_then(|n| n.parse::<usize>().ok())
                    .ok_or_else(|| format!("`{segment}`: expected name[index]"))?;
                (name, Some(index))
            }
            None => (*segment, None),
        };
        match index {
            None if last => {
                at.insert(name.to_owned(), value);
                return Ok(());
            }
            None => {
                let entry = at
                    .entry(name.to_owned())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                at = entry
                    .as_table_mut()
                    .ok_or_else(|| format!("`{name}` is not a table"))?;
            }
            Some(index) => {
                let items = at
                    .get_mut(name)
                    .and_then(|v| v.as_array_mut())
                    .ok_or_else(|| format!("`{name}` is not an array"))?;
                let count = items.len();
                let item = items
                    .get_mut(index)
                    .ok_or_else(|| format!("`{name}` has {count} elements, no [{index}]"))?;
                if last {
                    *item = value;
                    return Ok(());
                }
                at = item
                    .as_table_mut()
                    .ok_or_else(|| format!("`{name}[{index}]` is not a table"))?;
            }
        }
    }
    Ok(())
}

/// What the command line changes in a process's configuration: the cell description
/// (`--cell`) and `--set` overrides — keys of the process file, or `cell.<key>` of the cell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    pub cell: Option<PathBuf>,
    pub set: Vec<Override>,
}

/// The prefix of an override of the cell description.
pub const CELL_PREFIX: &str = "cell";

impl Overrides {
    /// The overrides of the process file.
    pub fn of_file(&self) -> Vec<Override> {
        self.set
            .iter()
            .filter(|item| item.strip_prefix(CELL_PREFIX).is_none())
            .cloned()
            .collect()
    }

    /// The overrides of the cell description, their `cell.` taken off.
    pub fn of_cell(&self) -> Vec<Override> {
        self.set
            .iter()
            .filter_map(|item| item.strip_prefix(CELL_PREFIX))
            .collect()
    }
}

/// A process's configuration file as read, and the cell description it names.
#[derive(Debug, Clone)]
pub struct ProcessFile<T> {
    pub document: Document,
    /// The file's own keys (`cell` taken out).
    pub file: T,
    pub cell: crate::Cell,
}

impl<T: DeserializeOwned> ProcessFile<T> {
    /// Reads the process file at `path` with `overrides`, then the cell it names in its
    /// `cell` key (relative to the file; `overrides.cell` instead when given).
    pub fn read(path: &Path, overrides: &Overrides) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path, overrides)
    }

    /// As [`ProcessFile::read`], the file's text given.
    pub fn parse(text: &str, path: &Path, overrides: &Overrides) -> Result<Self, ConfigFileError> {
        let mut document = Document::parse(text, path, &overrides.of_file(), &[CELL_PREFIX])?;
        let named = document.table.remove(CELL_PREFIX);
        // The file's own keys first: a typo in it is reported before anything of the cell.
        let file = document.deserialize()?;
        let cell_path = match (&overrides.cell, named) {
            (Some(path), _) => path.clone(),
            (None, Some(toml::Value::String(path))) => PathBuf::from(path),
            (None, Some(_)) => {
                return Err(document.invalid(CELL_PREFIX, "must name the cell description file"));
            }
            (None, None) => {
                return Err(document.invalid(
                    CELL_PREFIX,
                    "missing: name the cell description (e.g. cell = \"cells/crs-a465.toml\")",
                ));
            }
        };
        let cell = crate::Cell::load(&cell_path, &overrides.of_cell())?;
        Ok(Self {
            document,
            file,
            cell,
        })
    }
}

/// Reads and parses `path` as `T` (no layers beyond what it is based on, no overrides).
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigFileError> {
    Document::read(path, &[], &[])?.deserialize()
}

/// Parses `text`, reporting errors against `path`.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigFileError> {
    Document::parse(text, path, &[], &[])?.deserialize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Example {
        rate_hz: u32,
        #[serde(default)]
        bus: Bus,
        #[serde(default)]
        joints: Vec<Joint>,
    }

    #[derive(Debug, Default, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Bus {
        interface: String,
        #[serde(default)]
        file: String,
    }

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Joint {
        node_id: u8,
    }

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("vservo-config-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn errors_name_the_file_the_line_and_the_key() {
        let path = Path::new("/etc/vservo/example.toml");
        let text = "rate_hz = 100\n[bus]\ninterface = \"can0\"\nspeed = 3\n";
        let error = parse_toml::<Example>(text, path).unwrap_err().to_string();
        assert!(error.contains("example.toml"), "{error}");
        assert!(error.contains("line 4"), "{error}");
        assert!(error.contains("key `bus.speed`"), "{error}");
        assert!(error.contains("unknown field `speed`"), "{error}");

        let text = "rate_hz = \"fast\"\n";
        let error = parse_toml::<Example>(text, path).unwrap_err().to_string();
        assert!(
            error.contains("line 1") && error.contains("key `rate_hz`"),
            "{error}"
        );

        let text = "rate_hz = 1\n[[joints]]\nnode_id = 1\n[[joints]]\nnode_id = 300\n";
        let error = parse_toml::<Example>(text, path).unwrap_err().to_string();
        assert!(
            error.contains("line 5") && error.contains("key `joints[1].node_id`"),
            "{error}"
        );

        let error = parse_toml::<Example>("rate_hz = [", path).unwrap_err();
        assert!(
            matches!(error, ConfigFileError::Syntax { line: 1, .. }),
            "{error}"
        );

        let missing = read_toml::<Example>(Path::new("/nonexistent/vservo.toml")).unwrap_err();
        assert!(matches!(missing, ConfigFileError::Read { .. }));

        let invalid = ConfigFileError::invalid(path, "realtime.priority", "1..=99");
        assert_eq!(
            invalid.to_string(),
            "\"/etc/vservo/example.toml\": key `realtime.priority`: 1..=99"
        );
    }

    #[test]
    fn a_file_based_on_another_replaces_its_keys_and_resolves_its_own_paths() {
        let dir = scratch("based-on");
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(
            dir.join("sub/base.toml"),
            "rate_hz = 100\n[bus]\ninterface = \"can0\"\nfile = \"drives.toml\"\n[[joints]]\nnode_id = 1\n[[joints]]\nnode_id = 2\n",
        )
        .unwrap();
        let top = dir.join("top.toml");
        std::fs::write(
            &top,
            "based_on = \"sub/base.toml\"\n[bus]\ninterface = \"vcan0\"\n[[joints]]\nnode_id = 9\n",
        )
        .unwrap();
        let document = Document::read(&top, &[], &["bus.file"]).unwrap();
        let example: Example = document.deserialize().unwrap();
        assert_eq!(example.rate_hz, 100);
        assert_eq!(example.bus.interface, "vcan0");
        assert_eq!(
            Path::new(&example.bus.file),
            dir.join("sub").join("drives.toml")
        );
        // An array of tables is replaced whole.
        assert_eq!(example.joints, vec![Joint { node_id: 9 }]);
        // A bad value of the base is reported against the base.
        std::fs::write(&top, "based_on = \"sub/base.toml\"\nrate = 1\n").unwrap();
        let error = Document::read(&top, &[], &[])
            .unwrap()
            .deserialize::<Example>()
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("top.toml") && error.contains("line 2") && error.contains("`rate`"),
            "{error}"
        );
        let document = Document::read(&top, &[], &[]).unwrap();
        assert_eq!(
            document.locate("bus.interface"),
            (Origin::File(dir.join("sub/base.toml")), Some(3))
        );
        // A loop is refused.
        std::fs::write(&top, "based_on = \"top.toml\"\nrate_hz = 1\n").unwrap();
        assert!(matches!(
            Document::read(&top, &[], &[]),
            Err(ConfigFileError::BasedOn { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn overrides_set_typed_values_and_errors_name_them() {
        let path = Path::new("example.toml");
        let text = "rate_hz = 100\n[[joints]]\nnode_id = 1\n";
        let overrides: Vec<Override> = ["rate_hz=25", "bus.interface=vcan0", "joints[0].node_id=7"]
            .iter()
            .map(|text| text.parse().unwrap())
            .collect();
        let example: Example = Document::parse(text, path, &overrides, &[])
            .unwrap()
            .deserialize()
            .unwrap();
        assert_eq!(example.rate_hz, 25);
        assert_eq!(example.bus.interface, "vcan0");
        assert_eq!(example.joints[0].node_id, 7);

        let typo: Override = "bus.interfase=vcan0".parse().unwrap();
        let error = Document::parse(text, path, &[typo], &[])
            .unwrap()
            .deserialize::<Example>()
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("--set \"bus.interfase=vcan0\"") && error.contains("`bus.interfase`"),
            "{error}"
        );
        let wrong: Override = "rate_hz=fast".parse().unwrap();
        let error = Document::parse(text, path, &[wrong], &[])
            .unwrap()
            .deserialize::<Example>()
            .unwrap_err()
            .to_string();
        assert!(error.contains("--set \"rate_hz=fast\""), "{error}");
        let out_of_range: Override = "joints[3].node_id=1".parse().unwrap();
        assert!(matches!(
            Document::parse(text, path, &[out_of_range], &[]),
            Err(ConfigFileError::Override { .. })
        ));
        assert!("no-equals".parse::<Override>().is_err());
        assert!("a..b=1".parse::<Override>().is_err());
        let cell: Override = "cell.bus.interface=vcan0".parse().unwrap();
        assert_eq!(
            cell.strip_prefix("cell").map(|o| o.key),
            Some("bus.interface".to_owned())
        );
        assert_eq!(cell.strip_prefix("cel"), None);
    }
}
