//! The ERT trainer end to end: a model trained and exported here gives, through our fitter,
//! exactly the parts dlib 20's own `shape_predictor` gives with the same `.dat`
//! (tests/data/vision/goldens/ert_trained_tiny*.{dat,json}, made by
//! tests/data/vision/scripts/make_trained_dat_golden.py); and `landmarks train` / `test` /
//! `import` on files written here.

use std::path::{Path, PathBuf};

use airway_booth::cli::landmarks::{
    evaluate, load_set, LandmarksModelCommand, TestArgs, TrainArgs, TrainOptionArgs,
};
use airway_booth::cli::landmarks_exchange::{CorpusFormat, ImportArgs, SchemeArg};
use airway_booth::vision::detect::DlibRect;
use airway_booth::vision::ert::{dlib_gray, ShapePredictor};
use airway_booth::vision::face_augment::{augment, AugmentParams};
use airway_booth::vision::imglab::{BoxEntry, Dataset, ImageEntry};
use airway_booth::vision::landmark_error::IBUG68_OUTER_EYE_CORNERS;
use airway_booth::vision::landmark_formats::pts;
use airway_booth::vision::scheme::BuiltinScheme;
use rand::SeedableRng;

fn goldens_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/vision/goldens")
}

#[derive(serde::Deserialize)]
struct TinyGolden {
    model_sha256: String,
    cases: Vec<TinyCase>,
}

#[derive(serde::Deserialize)]
struct TinyCase {
    name: String,
    rect: DlibRect,
    parts: Vec<[i64; 2]>,
}

#[test]
fn exported_dat_gives_dlibs_points() {
    use sha2::Digest;
    let dir = goldens_dir();
    let bytes = std::fs::read(dir.join("ert_trained_tiny.dat")).unwrap();
    let golden: TinyGolden =
        serde_json::from_slice(&std::fs::read(dir.join("ert_trained_tiny_dlib.json")).unwrap())
            .unwrap();
    let digest: String = sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(digest, golden.model_sha256);
    let model = ShapePredictor::from_dlib_bytes(&bytes).unwrap();
    assert_eq!(model.num_parts(), 68);
    let image = dlib_gray(
        &image::open(dir.join("astronaut_face.png"))
            .unwrap()
            .to_rgb8(),
    );
    assert!(golden.cases.len() >= 3);
    for case in &golden.cases {
        let fit = model.fit(&image, case.rect);
        assert_eq!(fit.rounded(), case.parts, "case {}", case.name);
    }
}

#[derive(serde::Deserialize)]
struct Golden68 {
    cases: Vec<TinyCase>,
}

/// Perturbed copies of the golden face written as PNGs plus an imglab XML.
fn write_faces(dir: &Path, name: &str, count: usize, seed: u64) -> PathBuf {
    let goldens = goldens_dir();
    let source = dlib_gray(
        &image::open(goldens.join("astronaut_face.png"))
            .unwrap()
            .to_rgb8(),
    );
    let golden: Golden68 =
        serde_json::from_slice(&std::fs::read(goldens.join("ert_dlib68.json")).unwrap()).unwrap();
    let original = golden.cases.iter().find(|c| c.name == "original").unwrap();
    let parts: Vec<[f64; 2]> = original
        .parts
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64])
        .collect();
    let scheme = BuiltinScheme::Ibug68.load().unwrap();
    let mirror: Vec<usize> = (0..68).map(|i| scheme.mirror_of(i).unwrap()).collect();
    let names = Dataset::numbered_part_names(68);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut dataset = Dataset::default();
    for i in 0..count {
        let face = augment(
            &source,
            &parts,
            original.rect,
            Some(&mirror),
            &AugmentParams::default(),
            &mut rng,
        );
        let file = format!("{name}{i}.png");
        face.image.save(dir.join(&file)).unwrap();
        dataset.images.push(ImageEntry {
            file,
            boxes: vec![BoxEntry {
                rect: face.rect,
                ignore: false,
                label: None,
                parts: names.iter().cloned().zip(face.parts).collect(),
            }],
        });
    }
    let xml = dir.join(format!("{name}.xml"));
    dataset.write(&xml).unwrap();
    xml
}

fn small_options() -> TrainOptionArgs {
    TrainOptionArgs {
        cascade_depth: 4,
        tree_depth: 3,
        num_trees_per_cascade_level: 30,
        nu: 0.1,
        oversampling_amount: 10,
        oversampling_translation_jitter: 0.0,
        feature_pool_size: 200,
        lambda: 0.1,
        num_test_splits: 20,
        feature_pool_region_padding: 0.0,
        bounding_box_relative_padding: false,
        random_seed: "it".into(),
        num_threads: 2,
    }
}

/// `landmarks train` writes a native model and a `.dat` that load to the same predictor; on
/// held-out copies its error is well below the mean shape's (the model learnt the face), and
/// `landmarks test` reads the model and the XML.
#[test]
fn cli_train_export_and_test() {
    let dir = tempfile::tempdir().unwrap();
    let train_xml = write_faces(dir.path(), "train", 30, 1);
    let test_xml = write_faces(dir.path(), "test", 8, 2);
    let out = dir.path().join("model.awbert");
    let dat = dir.path().join("model.dat");
    let train = LandmarksModelCommand::Train(TrainArgs {
        xml: train_xml.clone(),
        out: out.clone(),
        options: small_options(),
        export_dat: Some(dat.clone()),
        cv_folds: 0,
        subject_key: airway_booth::cli::landmarks::SubjectKey::Dir,
        json: true,
    });
    airway_booth::cli::landmarks::run(&train).unwrap();
    let native = ShapePredictor::load(&out).unwrap();
    let exported = ShapePredictor::load(&dat).unwrap();
    assert_eq!(native.to_dlib_bytes(), exported.to_dlib_bytes());
    assert!(
        native.description().contains("30 images"),
        "{}",
        native.description()
    );

    let test_set = load_set(&test_xml).unwrap();
    let trained = evaluate(&native, &test_set, Some(IBUG68_OUTER_EYE_CORNERS));
    let mut untrained_options = small_options();
    untrained_options.cascade_depth = 1;
    untrained_options.num_trees_per_cascade_level = 1;
    untrained_options.nu = 1e-9;
    let train_set = load_set(&train_xml).unwrap();
    let mean_shape =
        airway_booth::vision::ert_train::train(&train_set.images, &untrained_options.options())
            .unwrap();
    let baseline = evaluate(&mean_shape, &test_set, Some(IBUG68_OUTER_EYE_CORNERS));
    assert!(
        trained.mean_error_px < 0.6 * baseline.mean_error_px,
        "trained {:.2} px vs mean shape {:.2} px",
        trained.mean_error_px,
        baseline.mean_error_px
    );
    assert_eq!(trained.objects, 8);
    assert_eq!(trained.ced.len(), 8);

    let test = LandmarksModelCommand::Test(TestArgs {
        model: out,
        xml: test_xml,
        eye_parts: None,
        json: true,
    });
    airway_booth::cli::landmarks::run(&test).unwrap();
    let wrong = LandmarksModelCommand::Test(TestArgs {
        model: dir.path().join("missing.dat"),
        xml: train_xml,
        eye_parts: None,
        json: true,
    });
    let err = format!(
        "{:#}",
        airway_booth::cli::landmarks::run(&wrong).unwrap_err()
    );
    assert!(err.contains("missing.dat"), "{err}");
}

/// A folder of 300-W style `.pts` files becomes a training XML; a bad file stops the import
/// with its name and nothing is written.
#[test]
fn pts_corpus_import() {
    let dir = tempfile::tempdir().unwrap();
    let xml = write_faces(dir.path(), "face", 3, 5);
    let dataset = Dataset::read(&xml).unwrap();
    let corpus = dir.path().join("corpus");
    std::fs::create_dir(&corpus).unwrap();
    for entry in &dataset.images {
        let stem = entry.file.trim_end_matches(".png");
        std::fs::copy(dir.path().join(&entry.file), corpus.join(&entry.file)).unwrap();
        let points: Vec<[f64; 2]> = entry.boxes[0].parts.values().copied().collect();
        std::fs::write(corpus.join(format!("{stem}.pts")), pts::to_string(&points)).unwrap();
    }
    let out = dir.path().join("imported.xml");
    let args = |out: &Path| ImportArgs {
        format: CorpusFormat::Pts,
        input: corpus.clone(),
        images: None,
        scheme: SchemeArg::Ibug68,
        box_margin: 0.1,
        out: out.to_path_buf(),
    };
    airway_booth::cli::landmarks_exchange::run(&args(&out)).unwrap();
    let imported = Dataset::read(&out).unwrap();
    assert_eq!(imported.images.len(), 3);
    for (a, b) in imported.images.iter().zip(&dataset.images) {
        for (name, p) in &b.boxes[0].parts {
            let q = a.boxes[0].parts[name];
            // imglab stores integers: at most half a pixel per axis from the .pts value.
            assert!(
                (p[0] - q[0]).abs() <= 0.5 && (p[1] - q[1]).abs() <= 0.5,
                "{name}: {p:?} {q:?}"
            );
        }
    }
    // One file with 67 points: the import names it and writes nothing.
    let bad = corpus.join("face1.pts");
    let mut points = pts::parse(&std::fs::read_to_string(&bad).unwrap(), "x").unwrap();
    points.pop();
    std::fs::write(&bad, pts::to_string(&points)).unwrap();
    let out2 = dir.path().join("second.xml");
    let err = format!(
        "{:#}",
        airway_booth::cli::landmarks_exchange::run(&args(&out2)).unwrap_err()
    );
    assert!(
        err.contains("image face1.png") && err.contains("67 points; the scheme has 68"),
        "{err}"
    );
    assert!(!out2.exists());
}
