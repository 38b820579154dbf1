//! The model file: built-in models, round trips, and every validation error.

use reachpose::anthropometry::{BUILTINS, builtin_model_file};
use reachpose::model::{ModelError, ModelFile};
use reachpose::sampling::Lcg;
use reachpose::{Model, kinematics};

const VARIANT: &str = include_str!("data/variant.json");

fn default_file() -> ModelFile {
    Model::default_model().to_file()
}

fn compile_err(file: &ModelFile) -> ModelError {
    Model::compile(file).expect_err("the model should be rejected")
}

#[test]
fn builtin_files_are_the_generators_output() {
    for spec in &BUILTINS {
        let shipped = Model::builtin(spec.name).unwrap();
        let generated = Model::compile(&builtin_model_file(spec)).unwrap();
        assert_eq!(
            shipped, generated,
            "models/{}.json is stale: run `cargo run -p reachpose --example generate_models`",
            spec.name
        );
    }
}

#[test]
fn builtins_have_the_papers_30_dofs_and_table_1_weights() {
    let spine_roles = ["lateral", "flexion", "twist"];
    let arm = [
        "clavicle_protraction",
        "clavicle_elevation",
        "shoulder_flexion",
        "shoulder_abduction",
        "shoulder_rotation",
        "elbow_flexion",
        "forearm_pronation",
        "wrist_flexion",
        "wrist_deviation",
    ];
    let mut expected_names = Vec::new();
    for joint in 1..=4 {
        for role in spine_roles {
            expected_names.push(format!("spine_{joint}_{role}"));
        }
    }
    for side in ["right", "left"] {
        for dof in arm {
            expected_names.push(format!("{side}_{dof}"));
        }
    }
    for name in Model::builtin_names() {
        let model = Model::builtin(name).unwrap();
        assert_eq!(model.dof_count(), 30, "{name}");
        let names: Vec<&str> = model.dofs().iter().map(|d| d.name.as_str()).collect();
        assert_eq!(names, expected_names, "{name}");
        assert_eq!(model.effector_index("right_hand"), Some(0));
        assert_eq!(model.effector_index("left_hand"), Some(1));
        for (i, dof) in model.dofs().iter().enumerate() {
            let q = i + 1; // the paper's 1-based numbering
            let expected = match q {
                1 | 4 | 7 | 10 => (100.0, 100.0),
                2 | 5 | 8 | 11 => (1000.0, 100.0),
                3 | 6 | 9 | 12 => (5.0, 5.0),
                13 | 22 => (75.0, 75.0),
                17 | 26 => (1.0, 50.0),
                _ => (1.0, 1.0),
            };
            assert_eq!(
                (dof.weight_neg, dof.weight_pos),
                expected,
                "{name} q{q} {}",
                dof.name
            );
            assert_eq!(dof.neutral, 0.0);
        }
        assert!(model.description().contains("ANSUR II"));
        assert!(model.description().contains("Winter"));
    }
}

#[test]
fn the_left_arm_mirrors_the_right() {
    // Mirrored targets give q_left = q_right, with the spine's lateral bend and twist
    // negated: so mirroring a posture that way mirrors both hands.
    let model = Model::default_model();
    let mut rng = Lcg(7);
    for _ in 0..20 {
        let q = rng.posture(&model);
        let mut mirrored = q.clone();
        for joint in 0..4 {
            mirrored[3 * joint] = -q[3 * joint];
            mirrored[3 * joint + 2] = -q[3 * joint + 2];
        }
        mirrored[12..21].copy_from_slice(&q[21..30]);
        mirrored[21..30].copy_from_slice(&q[12..21]);
        let hands = kinematics::effector_positions(&model, &q);
        let mirror_hands = kinematics::effector_positions(&model, &mirrored);
        for (a, b) in [(0, 1), (1, 0)] {
            let expected = [-hands[a].x, hands[a].y, hands[a].z];
            for c in 0..3 {
                assert!(
                    (mirror_hands[b][c] - expected[c]).abs() < 1e-9,
                    "{:?} vs {:?}",
                    mirror_hands[b],
                    expected
                );
            }
        }
    }
}

#[test]
fn larger_people_reach_further() {
    let reach = |name: &str| {
        let model = Model::builtin(name).unwrap();
        let q = model.neutral();
        let hands = kinematics::effector_positions(&model, &q);
        hands[0].norm()
    };
    assert!(reach("f05") < reach("m50"));
    assert!(reach("m50") < reach("m95"));
}

#[test]
fn json_round_trip_is_lossless() {
    for name in Model::builtin_names() {
        let model = Model::builtin(name).unwrap();
        let again = Model::from_json(&model.to_json()).unwrap();
        assert_eq!(model, again);
    }
    let variant = Model::from_json(VARIANT).unwrap();
    assert_eq!(Model::from_json(&variant.to_json()).unwrap(), variant);
}

#[test]
fn the_variant_model_differs_in_every_permitted_way() {
    let variant = Model::from_json(VARIANT).unwrap();
    assert_eq!(variant.dof_count(), 29);
    assert_eq!(variant.effector_count(), 3);
    assert!(variant.frames().iter().filter(|f| f.dof.is_none()).count() >= 3);
    assert!(variant.dofs().iter().any(|d| d.neutral != 0.0));
    assert!(variant.effectors().iter().any(|e| e.point.norm() > 0.0));
    let fixed_frames = variant
        .frames()
        .iter()
        .filter(|f| f.fixed != nalgebra::IsometryMatrix3::identity())
        .count();
    assert!(fixed_frames >= 3);
}

#[test]
fn unknown_builtin_names_the_known_ones() {
    let err = Model::builtin("m99").unwrap_err();
    assert!(err.to_string().contains("m50"), "{err}");
}

#[test]
fn parse_errors_name_the_field() {
    let text = VARIANT.replacen("\"lower\"", "\"lowre\"", 1);
    let err = Model::from_json(&text).unwrap_err().to_string();
    assert!(err.contains("lowre"), "{err}");

    let text = VARIANT.replacen("\"upper\": ", "\"upper_limit\": ", 1);
    let err = Model::from_json(&text).unwrap_err().to_string();
    assert!(err.contains("dofs[0].upper_limit: unknown field"), "{err}");

    let err = Model::from_json("{\"format\": ").unwrap_err();
    assert!(matches!(err, ModelError::Parse(_)));

    // JSON cannot spell NaN; an overflowing number is rejected by the parser.
    let text = VARIANT.replacen("\"lower\": -0.16", "\"lower\": -1e999", 1);
    let err = Model::from_json(&text).unwrap_err().to_string();
    assert!(
        err.contains("dofs[0].lower") && err.contains("out of range"),
        "{err}"
    );

    // A file on one line (as json.dump writes it): the error names the entry and field,
    // not only a column (it had said "missing field `theta` at line 1 column 335").
    let mut value: serde_json::Value = serde_json::from_str(VARIANT).unwrap();
    value["frames"][2].as_object_mut().unwrap().remove("theta");
    value["frames"][4]["dof"] = serde_json::json!(-1);
    let one_line = serde_json::to_string(&value).unwrap();
    let err = Model::from_json(&one_line).unwrap_err().to_string();
    assert!(err.contains("frames[2]: missing field `theta`"), "{err}");
    value["frames"][2]["theta"] = serde_json::json!(0.0);
    let err = Model::from_json(&serde_json::to_string(&value).unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("frames[4].dof: invalid value"), "{err}");
}

#[test]
fn wrong_format_is_rejected() {
    let mut file = default_file();
    file.format = "reachpose-model/2".into();
    assert!(matches!(compile_err(&file), ModelError::Format { .. }));
}

#[test]
fn unknown_parent_names_the_frame() {
    let mut file = default_file();
    file.frames[3].parent = Some("no_such_frame".into());
    let err = compile_err(&file);
    assert_eq!(
        err,
        ModelError::UnknownParent {
            frame: file.frames[3].name.clone(),
            parent: "no_such_frame".into()
        }
    );
    assert!(err.to_string().contains("no_such_frame"));
}

#[test]
fn a_frame_that_is_its_own_parent_is_named_so() {
    let mut file = default_file();
    file.frames[3].parent = Some(file.frames[3].name.clone());
    assert_eq!(
        compile_err(&file),
        ModelError::OwnParent {
            frame: file.frames[3].name.clone()
        }
    );
}

#[test]
fn parent_after_child_is_rejected() {
    let mut file = default_file();
    file.frames[2].parent = Some(file.frames[5].name.clone());
    assert!(matches!(
        compile_err(&file),
        ModelError::ParentAfterChild { .. }
    ));
}

#[test]
fn duplicate_names_are_rejected() {
    let mut file = default_file();
    file.dofs[4].name = file.dofs[3].name.clone();
    assert!(matches!(
        compile_err(&file),
        ModelError::DuplicateName { what: "dof", .. }
    ));

    let mut file = default_file();
    file.frames[4].name = file.frames[3].name.clone();
    assert!(matches!(
        compile_err(&file),
        ModelError::DuplicateName { what: "frame", .. }
    ));

    let mut file = default_file();
    file.end_effectors[1].name = file.end_effectors[0].name.clone();
    assert!(matches!(
        compile_err(&file),
        ModelError::DuplicateName {
            what: "end-effector",
            ..
        }
    ));
}

#[test]
fn names_must_be_identifiers() {
    for bad in ["", "9lives", "left hand", "hand.L", "ünïcode"] {
        let mut file = default_file();
        file.end_effectors[0].name = bad.into();
        assert!(
            matches!(compile_err(&file), ModelError::BadName { .. }),
            "{bad:?}"
        );
    }
    let mut file = default_file();
    file.frames[0].name = "spine-1".into();
    assert!(matches!(
        compile_err(&file),
        ModelError::BadName { what: "frame", .. }
    ));
}

#[test]
fn dof_indices_are_checked() {
    let mut file = default_file();
    file.frames[7].dof = Some(30);
    assert!(matches!(
        compile_err(&file),
        ModelError::DofOutOfRange { dof: 30, .. }
    ));

    let mut file = default_file();
    file.frames[7].dof = Some(3);
    assert!(matches!(
        compile_err(&file),
        ModelError::DofDrivenTwice { .. }
    ));

    let mut file = default_file();
    file.frames[7].dof = None;
    assert!(matches!(compile_err(&file), ModelError::DofUnused { .. }));
}

#[test]
fn limits_and_neutral_are_checked() {
    let mut file = default_file();
    file.dofs[5].lower = 1.0;
    file.dofs[5].upper = -1.0;
    let err = compile_err(&file);
    assert!(matches!(err, ModelError::LimitsReversed { .. }));
    assert!(err.to_string().contains(&file.dofs[5].name));

    let mut file = default_file();
    file.dofs[5].neutral = 3.0;
    assert!(matches!(
        compile_err(&file),
        ModelError::NeutralOutsideLimits { .. }
    ));

    let mut file = default_file();
    file.dofs[5].weight_pos = -1.0;
    assert!(matches!(
        compile_err(&file),
        ModelError::NegativeWeight { .. }
    ));
}

#[test]
fn non_finite_numbers_name_the_field() {
    type Corruption = Box<dyn Fn(&mut ModelFile)>;
    let cases: Vec<(Corruption, &str)> = vec![
        (Box::new(|f| f.dofs[2].lower = f64::NAN), "lower"),
        (Box::new(|f| f.dofs[2].upper = f64::INFINITY), "upper"),
        (Box::new(|f| f.dofs[2].weight_neg = f64::NAN), "weight_neg"),
        (Box::new(|f| f.frames[2].d = f64::NAN), "field d"),
        (Box::new(|f| f.frames[2].alpha = f64::NEG_INFINITY), "alpha"),
        (
            Box::new(|f| f.end_effectors[0].point[1] = f64::NAN),
            "point y",
        ),
        (
            Box::new(|f| {
                let mut rows = reachpose::model::IDENTITY_ROWS;
                rows[1][3] = f64::NAN;
                f.frames[2].fixed = Some(rows);
            }),
            "fixed[1][3]",
        ),
    ];
    for (corrupt, field) in cases {
        let mut file = default_file();
        corrupt(&mut file);
        let err = compile_err(&file);
        assert!(matches!(err, ModelError::NonFinite { .. }), "{err}");
        assert!(err.to_string().contains(field), "{err} lacks {field}");
    }
}

#[test]
fn fixed_transforms_must_be_rigid() {
    let mut scaled = reachpose::model::IDENTITY_ROWS;
    scaled[0][0] = 1.01;
    let mut reflection = reachpose::model::IDENTITY_ROWS;
    reflection[2][2] = -1.0;
    let mut projective = reachpose::model::IDENTITY_ROWS;
    projective[3][0] = 0.5;
    let mut nearly = reachpose::model::IDENTITY_ROWS;
    nearly[0][1] = 5e-7; // within the 1e-6 tolerance
    let mut last_row_nearly = reachpose::model::IDENTITY_ROWS;
    last_row_nearly[3][3] = 1.0 + 1e-10;
    let mut sheared = reachpose::model::IDENTITY_ROWS;
    sheared[0][1] = 3e-6;
    // A rotation about z written to six decimals, as a user's file holds it: |R^T R - I|
    // is 1.4e-6 and had refused it, though each entry is within 5e-7 of the rotation.
    let (s, c) = 0.64189f64.sin_cos();
    let round = |v: f64| (v * 1e6).round() / 1e6;
    let mut six_decimals = reachpose::model::IDENTITY_ROWS;
    six_decimals[0][0] = round(c);
    six_decimals[0][1] = round(-s);
    six_decimals[1][0] = round(s);
    six_decimals[1][1] = round(c);
    for (rows, ok) in [
        (scaled, false),
        (reflection, false),
        (projective, false),
        (sheared, false),
        (nearly, true),
        (last_row_nearly, true),
        (six_decimals, true),
    ] {
        let mut file = default_file();
        file.frames[4].fixed = Some(rows);
        let result = Model::compile(&file);
        if ok {
            assert!(result.is_ok(), "{result:?}");
        } else {
            let err = result.unwrap_err();
            assert!(matches!(err, ModelError::FixedNotRigid { .. }), "{err}");
            assert!(err.to_string().contains(&file.frames[4].name));
        }
    }
}

#[test]
fn effector_frames_must_exist() {
    let mut file = default_file();
    file.end_effectors[0].frame = "right_glove".into();
    let err = compile_err(&file);
    assert!(matches!(err, ModelError::UnknownEffectorFrame { .. }));
    assert!(err.to_string().contains("right_glove"));
}

#[test]
fn empty_models_are_rejected() {
    let mut file = default_file();
    file.end_effectors.clear();
    assert_eq!(
        compile_err(&file),
        ModelError::Empty {
            what: "end_effectors"
        }
    );
    let mut file = default_file();
    file.frames.clear();
    assert_eq!(compile_err(&file), ModelError::Empty { what: "frames" });
    let mut file = default_file();
    file.dofs.clear();
    assert_eq!(compile_err(&file), ModelError::Empty { what: "dofs" });
}

#[test]
fn the_elbows_straighten_their_arms_at_their_limit() {
    let straightening = |model: &Model| -> Vec<(String, f64)> {
        (0..model.dof_count())
            .filter_map(|i| {
                model
                    .straightening_limit(i)
                    .map(|limit| (model.dofs()[i].name.clone(), limit))
            })
            .collect()
    };
    for name in ["m50", "f05", "m95"] {
        let expected = vec![
            ("right_elbow_flexion".to_string(), 0.0),
            ("left_elbow_flexion".to_string(), 0.0),
        ];
        assert_eq!(straightening(&Model::builtin(name).unwrap()), expected);
    }
    assert_eq!(Model::default_model().straightening_limit(30), None);
    // A matter of geometry, not of where neutral is: the variant's elbows rest bent.
    let mut file = Model::from_json(VARIANT).unwrap().to_file();
    for dof in &mut file.dofs {
        if dof.name.ends_with("elbow_flexion") {
            dof.neutral = 1.0;
        }
    }
    let expected = vec![
        ("r_elbow_flexion".to_string(), 0.0),
        ("l_elbow_flexion".to_string(), 0.0),
    ];
    assert_eq!(straightening(&Model::compile(&file).unwrap()), expected);
}

/// A length so large that forward kinematics overflows (a link of 1e300 m) made the fast
/// solver loop forever and the reference one answer a miss of NaN: no body is longer
/// than the farthest target a solve accepts, so the model is refused, naming the field.
#[test]
fn lengths_beyond_any_reach_name_the_field() {
    type Corruption = Box<dyn Fn(&mut ModelFile)>;
    let cases: Vec<(Corruption, &str)> = vec![
        (Box::new(|f| f.frames[2].a = 1e300), "field a"),
        (Box::new(|f| f.frames[2].d = -2e6), "field d"),
        (Box::new(|f| f.end_effectors[0].point[2] = 1e7), "point z"),
        (
            Box::new(|f| {
                let mut rows = reachpose::model::IDENTITY_ROWS;
                rows[0][3] = -1e200;
                f.frames[2].fixed = Some(rows);
            }),
            "fixed[0][3]",
        ),
    ];
    for (corrupt, field) in cases {
        let mut file = default_file();
        corrupt(&mut file);
        let err = compile_err(&file);
        assert!(matches!(err, ModelError::TooLong { .. }), "{err}");
        assert!(err.to_string().contains(field), "{err} lacks {field}");
    }
    // A long but finite body is still a model.
    let mut file = default_file();
    file.frames[2].a = 1e5;
    assert!(Model::compile(&file).is_ok());
}

/// Limits of 1e308 made a DOF's range overflow to infinity: the solvers answered NaN
/// postures, the reference `unreachable` after 23,000 evaluations. A weight of 1e308
/// (2 w overflows) had the fast solver's QP shift its Hessian for ever. Both are refused,
/// naming the field.
#[test]
fn angles_and_weights_beyond_any_body_name_the_field() {
    type Corruption = Box<dyn Fn(&mut ModelFile)>;
    let angles: Vec<(Corruption, &str)> = vec![
        (
            Box::new(|f| {
                f.dofs[9].lower = -1e308;
                f.dofs[9].upper = 1e308;
            }),
            "dof \"spine_4_lateral\" field lower",
        ),
        (Box::new(|f| f.dofs[3].upper = 101.0), "field upper"),
        (Box::new(|f| f.frames[4].theta = -1e9), "field theta"),
        (Box::new(|f| f.frames[4].alpha = 200.0), "field alpha"),
    ];
    for (corrupt, field) in angles {
        let mut file = default_file();
        corrupt(&mut file);
        let err = compile_err(&file);
        assert!(matches!(err, ModelError::AngleTooLarge { .. }), "{err}");
        assert!(err.to_string().contains(field), "{err} lacks {field}");
    }
    let mut file = default_file();
    file.dofs[16].weight_neg = 1e308;
    let err = compile_err(&file);
    assert!(matches!(err, ModelError::WeightTooLarge { .. }), "{err}");
    assert!(err.to_string().contains("field weight_neg"), "{err}");
    // A joint of several turns and a heavy weight are still a model.
    let mut file = default_file();
    file.dofs[3].lower = -20.0;
    file.dofs[3].upper = 20.0;
    file.dofs[16].weight_pos = 1e9;
    assert!(Model::compile(&file).is_ok());
}
