//! The plugin host end to end: the example Geman–McClure plugin (a real cdylib built with the
//! workspace) is loaded by name from a TOML config and evaluated; ABI mismatch, missing symbol,
//! wrong kind, refused config and a panic inside the plugin all come back as clear errors.

use std::path::PathBuf;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::{load_plugin, PluginError, PluginKind, PluginRegistry};

/// The directory cargo put the workspace's cdylibs in (next to this test binary).
fn cdylib(stem: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let deps = exe.parent().expect("deps dir");
    let file = format!("lib{stem}.so");
    for dir in [deps.to_path_buf(), deps.join("..")] {
        if dir.join(&file).exists() {
            return dir.join(&file);
        }
    }
    panic!("{file} was not built next to {}", deps.display());
}

#[test]
fn geman_mcclure_loaded_by_name_from_config() {
    let so = cdylib("gluemap_plugin_geman_mcclure");
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("pipeline.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "[plugins]\nload = [\"{}\"]\n\n[bundle_adjustment]\nloss = \"geman_mcclure\"\nloss_scale = 2.0\n",
            so.display()
        ),
    )
    .unwrap();
    let cfg = PipelineConfig::load(&cfg_path, &[]).unwrap();
    let reg = PluginRegistry::with_dynamic(&cfg.plugins.load, dir.path()).unwrap();
    let info: Vec<_> = reg.list().into_iter().filter(|i| i.path.is_some()).collect();
    assert_eq!(info.len(), 1);
    assert_eq!(info[0].name, "geman_mcclure");
    assert_eq!(info[0].kind, PluginKind::RobustLoss);

    let ba = &cfg.bundle_adjustment;
    let loss = reg.create_loss(&ba.loss, ba.loss_scale, &toml::Table::new()).unwrap();
    // ρ(s) = b s / (b + s) with b = a² = 4.
    for &s in &[0.0, 0.5, 4.0, 100.0] {
        let [rho, d1, d2] = loss.evaluate(s).unwrap();
        let b = 4.0;
        assert!((rho - b * s / (b + s)).abs() < 1e-15);
        assert!((d1 - b * b / ((b + s) * (b + s))).abs() < 1e-15);
        assert!((d2 + 2.0 * b * b / ((b + s) * (b + s) * (b + s))).abs() < 1e-15);
    }
    assert!(loss.describe().contains("plugin"));

    // A panic inside the plugin (it asserts s >= 0) is an error; the host goes on.
    let err = loss.evaluate(-1.0).unwrap_err();
    assert!(err.message.contains("panicked"), "{err}");
    assert!(loss.evaluate(1.0).is_ok(), "plugin unusable after a caught panic");

    // Loading from several threads at once is fine (the loss is Sync).
    std::thread::scope(|sc| {
        for _ in 0..4 {
            sc.spawn(|| {
                for i in 0..1000 {
                    loss.evaluate(i as f64).unwrap();
                }
            });
        }
    });
}

#[test]
fn plugin_refusing_its_config_is_an_error() {
    let p = load_plugin(&cdylib("gluemap_plugin_geman_mcclure")).unwrap();
    let mut cfg = toml::Table::new();
    cfg.insert("scale".into(), toml::Value::Float(-3.0));
    let err = p.create_loss(&cfg).unwrap_err();
    assert!(matches!(err, PluginError::Create { .. }));
    assert!(err.to_string().contains("positive"), "{err}");
    let mut cfg = toml::Table::new();
    cfg.insert("colour".into(), toml::Value::String("blue".into()));
    assert!(p.create_loss(&cfg).unwrap_err().to_string().contains("colour"));
}

#[test]
fn abi_mismatch_is_refused() {
    let err = load_plugin(&cdylib("gluemap_plugin_test_abi_mismatch")).unwrap_err();
    match &err {
        PluginError::AbiMismatch { found: 999, expected, .. }
            if *expected == gluemap_core::plugin::abi::ABI_VERSION => {}
        other => panic!("expected an ABI mismatch, got {other}"),
    }
    assert!(err.to_string().contains("rebuild"), "{err}");
}

#[test]
fn library_without_entry_symbol_is_refused() {
    // Any shared library that is not a gluemap plugin: a proc-macro .so of this build.
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let other = std::fs::read_dir(deps)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("libthiserror_impl"))
                && p.extension().is_some_and(|e| e == "so")
        })
        .expect("a non-plugin .so in deps");
    let err = load_plugin(&other).unwrap_err();
    assert!(matches!(err, PluginError::MissingSymbol { .. }), "{err}");
    assert!(err.to_string().contains("gluemap_plugin_entry"));
}

#[test]
fn wrong_kind_is_refused() {
    let p = load_plugin(&cdylib("gluemap_plugin_geman_mcclure")).unwrap();
    assert_eq!(p.kind, PluginKind::RobustLoss);
    let err = p.expect_kind(PluginKind::Retriever).unwrap_err();
    assert!(matches!(
        err,
        PluginError::WrongKind { found: PluginKind::RobustLoss, expected: PluginKind::Retriever, .. }
    ));
    assert!(err.to_string().contains("robust-loss plugin, but a retriever was asked for"), "{err}");
    // Asking the registry for this name as a loss works; a name clash with a built-in does not.
    let mut reg = PluginRegistry::new();
    reg.load(&cdylib("gluemap_plugin_geman_mcclure")).unwrap();
    let err = reg.load(&cdylib("gluemap_plugin_geman_mcclure")).unwrap_err();
    assert!(matches!(err, PluginError::DuplicateName { .. }), "{err}");
}

/// A `.so` retriever replaces the built-in by config alone: `[retrieval] retriever = "id_window"`
/// with `[retrieval.options] window = 3` on 10 images of the bundled turntable gives exactly the
/// 9 + 8 + 7 = 24 candidate pairs whose ids are at most 3 apart (the built-in `auto` matches all
/// 45), and every verified pair in the output database is one of them.
#[test]
fn retriever_plugin_replaces_the_builtin_by_config_alone() {
    let so = cdylib("gluemap_plugin_id_window_retriever");
    let p = load_plugin(&so).unwrap();
    assert_eq!((p.kind, p.name.as_str()), (PluginKind::Retriever, "id_window"));
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let cfg = tmp.path().join("pipeline.toml");
    let images = tmp.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let source = gluemap_tests::repo_root().join("examples").join("turntable").join("images");
    let mut names: Vec<_> = std::fs::read_dir(&source).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    for name in names.iter().take(10) {
        std::fs::copy(source.join(name), images.join(name)).unwrap();
    }
    std::fs::write(
        &cfg,
        format!(
            "[run]\nimages = \"{}\"\noutput = \"{}\"\nthreads = 2\nseed = 0\n\
             [plugins]\nload = [\"{}\"]\n\
             [retrieval]\nretriever = \"id_window\"\n[retrieval.options]\nwindow = 3\n",
            images.display(),
            out.display(),
            so.display()
        ),
    )
    .unwrap();
    let o = gluemap_tests::run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["counts"]["candidate_pairs"].as_u64(), Some(24), "{}", report["counts"]);
    let db = rusqlite::Connection::open(out.join("database.db")).unwrap();
    let mut stmt = db.prepare("SELECT pair_id FROM two_view_geometries WHERE rows > 0").unwrap();
    let pairs: Vec<i64> = stmt.query_map([], |r| r.get(0)).unwrap().map(|r| r.unwrap()).collect();
    assert!(pairs.len() >= 15, "only {} verified pairs", pairs.len());
    for pair_id in pairs {
        let (id1, id2) = (pair_id / 2147483647, pair_id % 2147483647);
        assert!((id2 - id1).abs() <= 3 && id1 != id2, "pair ({id1}, {id2}) is outside the window");
    }

    // The standalone matcher takes the same plugin: on the run's features (matches removed),
    // `gluemap match --retriever id_window --load SO` (default window 2) verifies only the
    // 9 + 8 = 17 window pairs.
    let db_path = tmp.path().join("features.db");
    std::fs::copy(out.join("database.db"), &db_path).unwrap();
    {
        let db = rusqlite::Connection::open(&db_path).unwrap();
        db.execute_batch("DELETE FROM matches; DELETE FROM two_view_geometries;").unwrap();
    }
    let o = gluemap_tests::run_gluemap(&[
        "match",
        "--database",
        db_path.to_str().unwrap(),
        "--retriever",
        "id_window",
        "--load",
        so.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let db = rusqlite::Connection::open(&db_path).unwrap();
    let ids: Vec<i64> = db
        .prepare("SELECT pair_id FROM two_view_geometries")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(ids.len(), 17);
    assert!(ids.iter().all(|p| (p % 2147483647 - p / 2147483647).abs() <= 2));

    // A bad option is refused before any work, naming the plugin and the option.
    let out2 = tmp.path().join("out2");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("window = 3", "radius = 3")
        .replace(&out.display().to_string(), &out2.display().to_string());
    std::fs::write(&cfg, text).unwrap();
    let o = gluemap_tests::run_gluemap(&["--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("id_window") && err.contains("unknown option 'radius'"), "{err}");
    assert!(!out2.join("database.db").exists(), "nothing is written for a refused config");
}

/// The example `.so` pair scorer, created through the registry by the name a config uses: its
/// scores cross the ABI intact (inlier ratio, 0 below `min_inliers`), a pose is optional, a
/// refused option names the plugin.
#[test]
fn pair_scorer_plugin_scores_through_the_registry() {
    use gluemap_core::pipeline::stages::{ImagePair, PairEvidence};
    use gluemap_core::scene::Rigid3;
    let so = cdylib("gluemap_plugin_inlier_ratio_scorer");
    let reg = PluginRegistry::with_dynamic(&[so.clone()], std::path::Path::new("/")).unwrap();
    assert!(reg.has(PluginKind::PairScorer, "inlier_ratio"));
    let mut cfg = PipelineConfig::default();
    cfg.pair_scoring.options.insert("min_inliers".into(), toml::Value::Integer(20));
    let scorer = reg.create_pair_scorer("inlier_ratio", &cfg).unwrap();
    assert_eq!(scorer.name(), "inlier_ratio");
    let evidence = |a, b, m, i, pose: Option<Rigid3>| PairEvidence {
        pair: ImagePair::new(a, b),
        num_matches: m,
        num_inliers: i,
        cam2_from_cam1: pose,
        fundamental: None,
        names: Default::default(),
    };
    let scores = scorer
        .score(&[
            evidence(1, 2, 200, 150, Some(Rigid3::identity())),
            evidence(2, 3, 100, 19, None),
            evidence(3, 4, 40, 40, None),
        ])
        .unwrap();
    assert_eq!(scores, vec![0.75, 0.0, 1.0]);
    assert_eq!(scorer.score(&[]).unwrap(), Vec::<f64>::new());

    cfg.pair_scoring.options.insert("threshold".into(), toml::Value::Float(0.5));
    let err = reg.create_pair_scorer("inlier_ratio", &cfg).err().expect("refused option");
    assert!(
        err.to_string().contains("inlier_ratio") && err.to_string().contains("unknown option 'threshold'"),
        "{err}"
    );
}

/// Keypoints and descriptors of every image in a COLMAP database, by image name.
fn database_features(db: &std::path::Path) -> Vec<(String, Vec<u8>, Vec<u8>)> {
    let db = rusqlite::Connection::open(db).unwrap();
    let mut stmt = db
        .prepare(
            "SELECT images.name, keypoints.data, descriptors.data FROM images \
             JOIN keypoints ON keypoints.image_id = images.image_id \
             JOIN descriptors ON descriptors.image_id = images.image_id ORDER BY images.name",
        )
        .unwrap();
    stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?))).unwrap().map(|r| r.unwrap()).collect()
}

/// A `.so` feature extractor replaces the built-in by name: `sift_plugin` (the example in
/// plugins/sift-extractor-plugin, SIFT's code behind ABI kind 2) gives, through
/// `gluemap features --extractor sift_plugin --load SO`, the built-in's keypoints and
/// descriptors byte for byte; its options cross as a TOML table (`max_num_features = 300`
/// caps it as the built-in's flag does); a refused option and an unknown name exit 2.
#[test]
fn feature_extractor_plugin_gives_the_built_in_features_through_the_abi() {
    let so = cdylib("gluemap_plugin_sift_extractor");
    let p = load_plugin(&so).unwrap();
    assert_eq!((p.kind, p.name.as_str()), (PluginKind::FeatureExtractor, "sift_plugin"));
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let source = gluemap_tests::repo_root().join("examples").join("turntable").join("images");
    let mut names: Vec<_> = std::fs::read_dir(&source).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    for name in names.iter().take(3) {
        std::fs::copy(source.join(name), images.join(name)).unwrap();
    }
    let extract = |db: &str, extra: &[&str]| {
        let db = tmp.path().join(db);
        let mut args = vec!["features", "--images", images.to_str().unwrap(), "--database", db.to_str().unwrap()];
        args.extend_from_slice(extra);
        let o = gluemap_tests::run_gluemap(&args);
        (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned(), db)
    };
    let (code, err, builtin) = extract("builtin.db", &["--max-num-features", "300"]);
    assert_eq!(code, Some(0), "{err}");
    let so_arg = so.to_str().unwrap();
    let (code, err, plugin) = extract(
        "plugin.db",
        &["--extractor", "sift_plugin", "--load", so_arg, "--extractor-options", "max_num_features = 300"],
    );
    assert_eq!(code, Some(0), "{err}");
    let (a, b) = (database_features(&builtin), database_features(&plugin));
    assert_eq!(a.len(), 3);
    for ((na, ka, da), (nb, kb, db)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(ka.len() >= 24 * 100 && ka.len() <= 24 * 300 + 24 * 300, "{na}: {} keypoint bytes", ka.len());
        assert!(ka == kb && da == db, "{na}: the plugin's features differ from the built-in's");
    }
    let (code, err, _) = extract(
        "bad.db",
        &["--extractor", "sift_plugin", "--load", so_arg, "--extractor-options", "colour = \"blue\""],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("sift_plugin") && err.contains("unknown option 'colour'"), "{err}");
    let (code, err, _) = extract("bad2.db", &["--extractor", "surf"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no feature-extractor named 'surf'") && err.contains("sift"), "{err}");
}

/// A plugin created again with the same options (validation, then the stage) reuses its state
/// instead of creating a second one (a model loaded twice, a Ray cluster started twice); other
/// options get their own state; the controller releases them after the stage.
#[test]
fn plugin_states_are_reused_for_the_same_options_until_released() {
    let so = cdylib("gluemap_plugin_id_window_retriever");
    let reg = PluginRegistry::with_dynamic(&[so], std::path::Path::new("/")).unwrap();
    let mut cfg = PipelineConfig::default();
    cfg.retrieval.options.insert("window".into(), toml::Value::Integer(3));
    let kept = || reg.loaded()[0].kept_instances();
    let a = reg.create_retriever("id_window", &cfg).unwrap();
    let b = reg.create_retriever("id_window", &cfg).unwrap();
    assert_eq!(kept(), 1, "the same options share one state");
    cfg.retrieval.options.insert("window".into(), toml::Value::Integer(4));
    let c = reg.create_retriever("id_window", &cfg).unwrap();
    assert_eq!(kept(), 2);
    reg.release_instances(PluginKind::Retriever);
    assert_eq!(kept(), 0);
    // Released states stay valid for the users that hold them.
    use gluemap_core::pipeline::stages::{Features, RetrievalInput};
    let f = Features::default();
    let images: Vec<RetrievalInput<'_>> =
        (1..=6).map(|id| RetrievalInput { image_id: id, name: "x", features: &f }).collect();
    assert_eq!(a.candidate_pairs(&images).unwrap(), b.candidate_pairs(&images).unwrap());
    assert_eq!(a.candidate_pairs(&images).unwrap().len(), 5 + 4 + 3);
    assert_eq!(c.candidate_pairs(&images).unwrap().len(), 5 + 4 + 3 + 2);
}
