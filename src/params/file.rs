//! `Params` as a TOML file: [`Params::to_toml`] writes every field with its doc comment above
//! it (the defaults' file is what `stereovo params` prints, for a user to copy and edit), and
//! [`Params::from_toml`] reads one back. A file may set any subset of the fields; the rest
//! keep their defaults. An unknown key or a value of the wrong type is an error naming the
//! file, the line and the dotted field (`stereo.max_disparity`).
//!
//! The field names and their order come from the serde derive and the descriptions from the
//! doc comments (the `documented` derive), so a field added to a section needs nothing here.

use std::fmt::Write as _;
use std::path::Path;

use documented::DocumentedFields;
use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};

use super::Params;
use crate::base::error::{Error, Result};

impl Params {
    /// The parameters as TOML, every field preceded by its description. Pixel ranges that
    /// are unset (derived from the rig) are written commented out, so the text reads back to
    /// exactly these parameters.
    pub fn to_toml(&self) -> String {
        let mut out = String::from(
            "# stereovo parameters. Every field is optional: a missing one keeps its default.\n\
             # Pixel ranges left commented out are derived from the rig (see [scene]).\n",
        );
        // Destructured without `..`: a new top-level field fails to compile until written here.
        let Params {
            preprocess,
            harris,
            stereo,
            lk,
            temporal,
            motion,
            keyframe,
            window,
            scene,
            check,
            selfcal,
            scale_space,
            threads,
        } = self;
        out.push('\n');
        write_doc(&mut out, Params::get_field_docs("threads").unwrap_or(""));
        let _ = writeln!(out, "threads = {threads}");
        section(&mut out, "preprocess", preprocess);
        section(&mut out, "harris", harris);
        section(&mut out, "stereo", stereo);
        section(&mut out, "lk", lk);
        section(&mut out, "temporal", temporal);
        section(&mut out, "motion", motion);
        section(&mut out, "keyframe", keyframe);
        section(&mut out, "window", window);
        section(&mut out, "scene", scene);
        section(&mut out, "check", check);
        section(&mut out, "selfcal", selfcal);
        section(&mut out, "scale_space", scale_space);
        out
    }

    /// Every field's dotted name (`threads`, `stereo.max_disparity`, ...), in the order of
    /// [`Params::to_toml`].
    pub fn field_names() -> Vec<String> {
        let mut v = Vec::new();
        for top in field_names::<Params>() {
            let sub = match *top {
                "preprocess" => field_names::<crate::features::preprocess::PreprocessParams>(),
                "harris" => field_names::<crate::features::harris::HarrisParams>(),
                "stereo" => field_names::<crate::features::ncc::StereoParams>(),
                "lk" => field_names::<crate::features::lk::LkParams>(),
                "temporal" => field_names::<crate::features::temporal::TemporalParams>(),
                "motion" => field_names::<crate::motion::MotionParams>(),
                "keyframe" => field_names::<super::KeyframeParams>(),
                "window" => field_names::<super::WindowParams>(),
                "scene" => field_names::<super::SceneParams>(),
                "check" => field_names::<super::CheckParams>(),
                "selfcal" => field_names::<super::SelfCalParams>(),
                "scale_space" => field_names::<crate::features::scale_space::ScaleSpaceParams>(),
                _ => &[],
            };
            if sub.is_empty() {
                v.push(top.to_string());
            }
            v.extend(sub.iter().map(|f| format!("{top}.{f}")));
        }
        v
    }

    /// Parameters from TOML text; `name` (a file name) labels the errors. Missing fields keep
    /// their defaults; the result is validated.
    pub fn from_toml_named(text: &str, name: &str) -> Result<Params> {
        let p: Params = toml::from_str(text).map_err(|e| toml_error(&e, text, name))?;
        p.validate()?;
        Ok(p)
    }

    /// Parameters from TOML text (see [`Params::from_toml_named`]).
    ///
    /// ```
    /// let p = stereovo::Params::from_toml("[stereo]\nmax_disparity = 128\n").unwrap();
    /// assert_eq!(p.stereo.max_disparity, Some(128));
    /// assert_eq!(stereovo::Params::from_toml(&p.to_toml()).unwrap(), p);
    /// ```
    pub fn from_toml(text: &str) -> Result<Params> {
        Self::from_toml_named(text, "<params>")
    }

    /// Parameters from a TOML file, such as the presets in `configs/`.
    pub fn from_file(path: &Path) -> Result<Params> {
        let text = crate::base::file::read_text(path)?;
        Self::from_toml_named(&text, &path.display().to_string())
    }
}

/// `[name]` and every field of `value`, each with its doc comment.
fn section<S>(out: &mut String, name: &str, value: &S)
where
    S: Serialize + for<'de> Deserialize<'de> + DocumentedFields,
{
    let _ = writeln!(out, "\n[{name}]");
    let table = toml::Table::try_from(value).unwrap_or_default();
    for field in field_names::<S>() {
        out.push('\n');
        write_doc(out, S::get_field_docs(field).unwrap_or(""));
        match table.get(*field) {
            Some(v) => {
                let _ = writeln!(out, "{field} = {}", value_text(v));
            }
            None => {
                let _ = writeln!(out, "# {field} = (unset: derived from the rig)");
            }
        }
    }
}

/// A doc comment as `# ` lines, with rustdoc links reduced to their text.
fn write_doc(out: &mut String, doc: &str) {
    for line in doc.lines() {
        let _ = writeln!(out, "# {}", strip_links(line).trim_end());
    }
}

/// "[`a`](crate::x::a)" -> "`a`".
fn strip_links(line: &str) -> String {
    let mut s = String::with_capacity(line.len());
    let mut rest = line;
    while let Some(i) = rest.find("](") {
        let Some(j) = rest[i..].find(')') else { break };
        s.push_str(&rest[..i]);
        rest = &rest[i + j + 1..];
    }
    s.push_str(rest);
    s.replace("[`", "`")
}

/// A scalar as TOML. Floats that are exactly an f32 (the f32 fields) are written with the
/// f32's shortest digits ("0.8", not "0.800000011920929"); they read back to the same f32.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(f) if (*f as f32) as f64 == *f && f.is_finite() => {
            let s = format!("{}", *f as f32);
            if s.contains(['.', 'e', 'E']) {
                s
            } else {
                format!("{s}.0")
            }
        }
        other => other.to_string(),
    }
}

/// A toml error as [`Error::Parse`] with the line and the dotted field it is about.
fn toml_error(e: &toml::de::Error, text: &str, name: &str) -> Error {
    let at = e.span().map_or(0, |s| s.start.min(text.len()));
    let line = text[..at].matches('\n').count() + 1;
    let line_text = text[text[..at].rfind('\n').map_or(0, |i| i + 1)..]
        .lines()
        .next()
        .unwrap_or("");
    // The section: the last `[header]` above the line.
    let section = text[..at]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && !l.starts_with("[["))
        .map(|l| l.trim_matches(['[', ']']).trim().to_string());
    let key = line_text
        .split_once('=')
        .map(|(k, _)| k.trim().trim_matches('"').to_string());
    let field = match (section, key) {
        (Some(s), Some(k)) => format!("{s}.{k}"),
        (None, Some(k)) => k,
        (Some(s), None) => s,
        (None, None) => "params".into(),
    };
    Error::Parse {
        path: name.to_string(),
        line,
        field,
        reason: e.message().trim().to_string(),
    }
}

/// The field names of a struct in declaration order, from its derived `Deserialize` (which
/// hands them to `deserialize_struct`).
fn field_names<'de, T: Deserialize<'de>>() -> &'static [&'static str] {
    let mut names = None;
    let _ = T::deserialize(Probe(&mut names));
    names.unwrap_or(&[])
}

struct Probe<'a>(&'a mut Option<&'static [&'static str]>);

impl<'de> Deserializer<'de> for Probe<'_> {
    type Error = de::value::Error;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> std::result::Result<V::Value, Self::Error> {
        Err(de::Error::custom("field names only"))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        _: V,
    ) -> std::result::Result<V::Value, Self::Error> {
        *self.0 = Some(fields);
        Err(de::Error::custom("field names only"))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
        ignored_any
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_presets_round_trip() {
        for p in [
            Params::default(),
            Params::paper_rig(),
            Params::paper_quest(),
        ] {
            let text = p.to_toml();
            assert_eq!(Params::from_toml(&text).unwrap(), p, "{text}");
        }
    }

    #[test]
    fn every_field_is_written_with_a_description() {
        let text = Params::default().to_toml();
        for f in field_names::<crate::features::harris::HarrisParams>() {
            assert!(text.contains(&format!("\n{f} = ")) || text.contains(&format!("# {f} = ")));
        }
        assert!(text.contains("# max_disparity = (unset: derived from the rig)"));
        assert!(text.contains("min_score = 0.8\n"), "{text}");
        // Every value line has a comment line above it.
        let lines: Vec<&str> = text.lines().collect();
        for (i, l) in lines.iter().enumerate() {
            if l.contains(" = ") && !l.starts_with('#') {
                assert!(lines[i - 1].starts_with('#'), "no description for {l}");
            }
        }
    }

    #[test]
    fn an_empty_file_is_the_defaults_and_a_partial_one_changes_only_its_fields() {
        assert_eq!(Params::from_toml("").unwrap(), Params::default());
        let p = Params::from_toml("threads = 1\n[check]\nhistory = 4\n").unwrap();
        let mut q = Params {
            threads: 1,
            ..Default::default()
        };
        q.check.history = 4;
        assert_eq!(p, q);
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_file_line_and_field() {
        let e = Params::from_toml_named("threads = 1\n\n[stereo]\nmax_disparty = 3\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("my.toml:4: cannot parse `stereo.max_disparty`"),
            "{e}"
        );
        assert!(e.contains("unknown field"), "{e}");
        let e = Params::from_toml_named("[motion]\nseed = 1\nrefine = \"yes\"\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("my.toml:3: cannot parse `motion.refine`"),
            "{e}"
        );
        let e = Params::from_toml("[nope]\nx = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `nope`"), "{e}");
        // Out of range: the validation names the field.
        let e = Params::from_toml("[check]\nhistory = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("check.history"), "{e}");
    }

    #[test]
    fn field_names_cover_every_written_field() {
        let names = Params::field_names();
        assert!(names.contains(&"threads".to_string()));
        assert!(names.contains(&"check.history".to_string()));
        let text = Params::default().to_toml();
        let written = text
            .lines()
            .filter(|l| l.contains(" = ") && (!l.starts_with('#') || l.contains("(unset")))
            .count();
        assert_eq!(written, names.len());
    }

    #[test]
    fn strip_links_keeps_the_text() {
        assert_eq!(
            strip_links("see [`HarrisParams::bucket_size_for`](crate::features::harris::X) here"),
            "see `HarrisParams::bucket_size_for` here"
        );
    }
}
