//! Every parameter has a documented range, and every value outside it is an error that names
//! the field: each field is set, one at a time, to NaN, ±inf, -1, 0 and 1e12 (as a real and as
//! an integer) in a parameter file. A value the range accepts must build a pipeline that runs
//! frames to an end (a status or a typed error, never a hang or a panic). `docs/parameters.md`
//! is the table these ranges print (`STEREOVO_BLESS=1` rewrites it).

use stereovo::base::range::Range;
use stereovo::{Params, StereoOdometry};

const VALUES: [&str; 8] = [
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e12",
    "1000000000000",
    "-1.0",
];

fn file_setting(name: &str, value: &str) -> String {
    match name.split_once('.') {
        Some((section, field)) => format!("[{section}]\n{field} = {value}\n"),
        None => format!("{name} = {value}\n"),
    }
}

/// Whether `range` accepts the TOML literal `lit`.
fn accepts(range: &Range, lit: &str) -> bool {
    let is_int = lit.parse::<i128>().is_ok();
    match range {
        Range::Bool => false,
        Range::Int { .. } => is_int && range.accepts_int(lit.parse().unwrap()),
        Range::Real { .. } => {
            let v: f64 = match lit {
                "nan" => f64::NAN,
                "inf" => f64::INFINITY,
                "-inf" => f64::NEG_INFINITY,
                _ => lit.parse().unwrap(),
            };
            range.accepts_real(v)
        }
    }
}

/// Values a field's range accepts that another field's value refuses (the defaults' rule
/// between the two, named in the error).
const CROSS_FIELD: [(&str, &str); 2] = [
    ("harris.buckets", "0"),        // needed while bucket_size is derived
    ("harris.max_per_bucket", "0"), // needed while bucketing
];

#[test]
fn every_field_has_a_range_in_the_files_order() {
    let names = Params::field_names();
    let ranged: Vec<String> = Params::ranges()
        .iter()
        .map(|r| r.name.to_string())
        .collect();
    assert_eq!(
        names, ranged,
        "Params::ranges() must list every field, in order"
    );
}

#[test]
fn every_field_at_every_extreme_value_is_a_named_error_or_in_its_range() {
    let seq = stereovo::synth::demo_sequence(3);
    let mut accepted = Vec::new();
    for r in Params::ranges() {
        for lit in VALUES {
            let text = file_setting(r.name, lit);
            let got = Params::from_toml(&text);
            let expect_ok = accepts(&r.range, lit);
            match (&got, expect_ok) {
                (Ok(_), true) => accepted.push((r.name, lit, got.unwrap())),
                (Err(e), false) => assert!(
                    e.to_string().contains(r.name),
                    "{} = {lit}: the error must name the field: {e}",
                    r.name
                ),
                (Err(e), true) => assert!(
                    CROSS_FIELD.contains(&(r.name, lit)) && e.to_string().contains(r.name),
                    "{} = {lit} is in its range {} but refused: {e}",
                    r.name,
                    r.range.describe()
                ),
                (Ok(_), false) => panic!(
                    "{} = {lit} is outside its range {} but accepted",
                    r.name,
                    r.range.describe()
                ),
            }
        }
    }
    // Measured: 37 accepted settings (mostly 0 and -1 where a range starts there).
    assert!(accepted.len() > 20, "{} accepted", accepted.len());
    for (name, lit, p) in accepted {
        let mut vo = match StereoOdometry::new(&seq.rig, &p) {
            Ok(vo) => vo,
            Err(e) => {
                // A value valid alone but not for this rig: a typed error naming it.
                assert!(e.to_string().contains(name), "{name} = {lit}: {e}");
                continue;
            }
        };
        for (l, rr) in seq.left.iter().zip(&seq.right) {
            let _ = vo.process(&l.view().unwrap(), &rr.view().unwrap());
        }
        assert_eq!(vo.statuses().len(), 3, "{name} = {lit}");
    }
}

/// The rows of the issue that found them, each by name.
#[test]
fn the_values_that_hung_or_misled_are_refused_by_name() {
    for (text, field) in [
        (
            "[lk]\nmax_iterations = 1000000000000\nepsilon = 0.0\n",
            "lk.max_iterations",
        ),
        ("[lk]\nepsilon = -1\n", "lk.epsilon"),
        ("[lk]\nepsilon = nan\n", "lk.epsilon"),
        ("[lk]\nmax_shift = nan\n", "lk.max_shift"),
        ("[lk]\nmax_shift = -5\n", "lk.max_shift"),
        (
            "[stereo]\nuniqueness_margin = nan\n",
            "stereo.uniqueness_margin",
        ),
        ("[stereo]\nlr_tolerance = nan\n", "stereo.lr_tolerance"),
        ("[stereo]\nmin_patch_std = nan\n", "stereo.min_patch_std"),
        (
            "[temporal]\nuniqueness_margin = nan\n",
            "temporal.uniqueness_margin",
        ),
        (
            "[temporal]\ncircular_tolerance = nan\n",
            "temporal.circular_tolerance",
        ),
        ("[motion]\nhuber = inf\n", "motion.huber"),
        ("[harris]\nborder = 1000000000\n", "harris.border"),
        ("[harris]\nnms_radius = 1000000000\n", "harris.nms_radius"),
        (
            "[motion]\nmin_inliers = 1000000000000\n",
            "motion.min_inliers",
        ),
        ("threads = 100000\n", "threads"),
    ] {
        let e = Params::from_toml(text).unwrap_err().to_string();
        assert!(e.contains(field), "{text:?}: {e}");
    }
}

fn table() -> String {
    let mut s = String::from(
        "# Parameter ranges\n\n\
         Every parameter of a `--params` file (and of `stereovo_rs.Params`) and the values it \
         accepts; any other value, NaN and infinities included, is an error naming the field. \
         `(a, b]` excludes a and includes b; `a..=b` is an integer from a to b; an optional \
         integer may also be left unset (derived from the rig). The upper bounds of counts keep \
         a frame's work and memory bounded. The defaults are in `stereovo params`.\n\n\
         This file is generated from `Params::ranges()` by `tests/params_ranges.rs` \
         (`STEREOVO_BLESS=1 cargo test --release --test params_ranges` rewrites it).\n\n\
         | parameter | range | note |\n| --- | --- | --- |\n",
    );
    for r in Params::ranges() {
        s.push_str(&format!(
            "| `{}` | {} | {} |\n",
            r.name,
            r.range.describe(),
            r.note
        ));
    }
    s.push_str(&format!(
        "\n## Image size\n\n\
         A camera may declare, and an image may decode to, at most {} pixels (16384 x 16384): \
         a larger declared size is almost always a wrong resolution field, refused before any \
         buffer is allocated. A larger sensor sets the bound with the environment variable \
         `{}` (a whole number of pixels, 64 to {}). Image files are read up to {} MiB (4 bytes a \
         pixel of a raised bound), other input files up to {} MiB.\n",
        stereovo::base::limits::DEFAULT_MAX_PIXELS,
        stereovo::base::limits::MAX_PIXELS_VAR,
        stereovo::base::limits::MAX_PIXELS_CEILING,
        stereovo::base::file::MAX_IMAGE_BYTES >> 20,
        stereovo::base::file::MAX_TEXT_BYTES >> 20,
    ));
    s
}

#[test]
fn the_docs_table_is_the_ranges() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/parameters.md");
    let want = table();
    if std::env::var_os("STEREOVO_BLESS").is_some() {
        std::fs::write(&path, &want).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert_eq!(
        have, want,
        "docs/parameters.md is out of date: STEREOVO_BLESS=1 rewrites it"
    );
}
