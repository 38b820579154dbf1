//! Every written file read back with an independent reader (the `gltf` crate for glTF)
//! and compared with the engine's forward kinematics.

use nalgebra::{IsometryMatrix3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};
use reachpose::body::BodyPosture;
use reachpose::paper::TARGET_SETS;
use reachpose::{Model, Problem, SolveOptions, kinematics, solve};
use reachpose_export::{HumanExport, MarkedTargets, Scene, glb, usd};

/// Per animated node: its keyed translations and rotations.
type Keys = std::collections::HashMap<usize, (Vec<[f32; 3]>, Vec<[f32; 4]>)>;

const VARIANT: &str = include_str!("../../reachpose/tests/data/variant.json");

fn paper_postures(model: &Model) -> (Vec<Vec<f64>>, Vec<MarkedTargets>) {
    let mut postures = Vec::new();
    let mut targets = Vec::new();
    for set in TARGET_SETS {
        let problem = Problem::new()
            .with_target(0, set.right())
            .with_target(1, set.left());
        let solution = solve(model, &problem, &SolveOptions::default()).unwrap();
        postures.push(solution.q);
        targets.push(vec![(0, set.right()), (1, set.left())]);
    }
    (postures, targets)
}

fn local(node: &gltf::Node) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| node.transform().matrix()[c][r] as f64)
}

/// World matrices of every node of the default scene, by name.
fn node_worlds(document: &gltf::Document) -> std::collections::HashMap<String, Matrix4<f64>> {
    fn walk(
        node: gltf::Node,
        parent: Matrix4<f64>,
        out: &mut std::collections::HashMap<String, Matrix4<f64>>,
    ) {
        let world = parent * local(&node);
        if let Some(name) = node.name() {
            out.insert(name.to_string(), world);
        }
        for child in node.children() {
            walk(child, world, out);
        }
    }
    let mut out = std::collections::HashMap::new();
    let scene = document.default_scene().unwrap();
    for node in scene.nodes() {
        walk(node, Matrix4::identity(), &mut out);
    }
    out
}

fn assert_close(a: &Matrix4<f64>, b: &Matrix4<f64>, tolerance: f64, what: &str) {
    let difference = (a - b).amax();
    assert!(difference < tolerance, "{what}: differs by {difference}");
}

#[test]
fn a_single_posture_is_held_in_the_joint_nodes() {
    let model = Model::default_model();
    let (postures, targets) = paper_postures(&model);
    let placement = IsometryMatrix3::from_parts(
        Translation3::new(1.0, 0.5, -2.0),
        nalgebra::Rotation3::from_euler_angles(0.1, 0.7, -0.2),
    );
    let export = HumanExport {
        targets: &targets[..1],
        placement,
        provenance: serde_json::json!({"model": model.name(), "solver": "reference"}),
        ..HumanExport::new(&model, &postures[..1])
    };
    let bytes = glb(&export).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let worlds = node_worlds(&gltf.document);
    let fk = kinematics::frame_transforms(&model, &postures[0]);
    for (frame, transform) in model.frames().iter().zip(&fk) {
        let expected = (placement * transform).to_homogeneous();
        assert_close(&worlds[&frame.name], &expected, 1e-5, &frame.name);
    }
    // The end nodes sit on the targets.
    for (e, target) in &targets[0] {
        let name = format!("{}_end", model.effectors()[*e].name);
        let at = worlds[&name].column(3).xyz();
        let expected = placement * nalgebra::Point3::from(*target);
        assert!((at - expected.coords).norm() < 1e-4, "{name}");
        let marker = format!("target_{}", model.effectors()[*e].name);
        assert!((worlds[&marker].column(3).xyz() - expected.coords).norm() < 1e-6);
    }
    // One skin over every joint, inverse bind matrices of the neutral posture.
    let skin = gltf.document.skins().next().unwrap();
    assert_eq!(
        skin.joints().count(),
        1 + model.frame_count() + model.effector_count()
    );
    let blob = gltf.blob.as_deref().unwrap();
    let reader = skin.reader(|_| Some(blob));
    let ibms: Vec<[[f32; 4]; 4]> = reader.read_inverse_bind_matrices().unwrap().collect();
    let neutral = kinematics::frame_transforms(&model, &model.neutral());
    for (f, transform) in neutral.iter().enumerate() {
        let ibm = Matrix4::from_fn(|r, c| ibms[f + 1][c][r] as f64);
        assert_close(
            &(ibm * transform.to_homogeneous()),
            &Matrix4::identity(),
            1e-5,
            "ibm",
        );
    }
    // The body mesh: skinned, at the scene root, untransformed.
    let body = gltf
        .document
        .nodes()
        .find(|n| n.mesh().is_some() && n.skin().is_some())
        .unwrap();
    assert!(
        gltf.document
            .default_scene()
            .unwrap()
            .nodes()
            .any(|n| n.index() == body.index())
    );
    assert_eq!(local(&body), Matrix4::identity());
    let primitive = body.mesh().unwrap().primitives().next().unwrap();
    let reader = primitive.reader(|_| Some(blob));
    let joints: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    assert!(
        joints
            .iter()
            .all(|j| (j[0] as usize) < skin.joints().count())
    );
    // Provenance.
    let extras = gltf.document.as_json().asset.extras.as_ref().unwrap().get();
    assert!(extras.contains("reference"));
}

#[test]
fn several_postures_become_an_animation_at_24_per_second() {
    let model = Model::default_model();
    let (postures, targets) = paper_postures(&model);
    let export = HumanExport {
        targets: &targets,
        ..HumanExport::new(&model, &postures)
    };
    let bytes = glb(&export).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = gltf.blob.as_deref().unwrap();
    let animation = gltf.document.animations().next().unwrap();
    // Rebuild every node's local transform at each key from the channels.
    let mut keyed = Keys::new();
    for channel in animation.channels() {
        let reader = channel.reader(|_| Some(blob));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        assert_eq!(times.len(), 3);
        for (k, &t) in times.iter().enumerate() {
            assert!(k as f64 / 24.0 - f64::from(t) < 1e-8, "key {k} at {t}");
        }
        let entry = keyed.entry(channel.target().node().index()).or_default();
        match reader.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(t) => entry.0 = t.collect(),
            gltf::animation::util::ReadOutputs::Rotations(r) => entry.1 = r.into_f32().collect(),
            _ => panic!("unexpected channel"),
        }
    }
    let nodes: Vec<gltf::Node> = gltf.document.nodes().collect();
    let mut parents = vec![None; nodes.len()];
    for node in &nodes {
        for child in node.children() {
            parents[child.index()] = Some(node.index());
        }
    }
    for (k, q) in postures.iter().enumerate() {
        let local_at = |i: usize| match keyed.get(&i) {
            Some((t, r)) if !r.is_empty() => {
                let r = r[k];
                let rotation = UnitQuaternion::from_quaternion(Quaternion::new(
                    r[3] as f64,
                    r[0] as f64,
                    r[1] as f64,
                    r[2] as f64,
                ));
                let t = Vector3::new(t[k][0] as f64, t[k][1] as f64, t[k][2] as f64);
                nalgebra::Isometry3::from_parts(t.into(), rotation).to_homogeneous()
            }
            _ => local(&nodes[i]),
        };
        let world = |mut i: usize| {
            let mut m = local_at(i);
            while let Some(p) = parents[i] {
                m = local_at(p) * m;
                i = p;
            }
            m
        };
        let fk = kinematics::frame_transforms(&model, q);
        for (frame, transform) in model.frames().iter().zip(&fk) {
            let index = nodes
                .iter()
                .position(|n| n.name() == Some(&frame.name))
                .unwrap();
            assert_close(
                &world(index),
                &transform.to_homogeneous(),
                1e-5,
                &frame.name,
            );
        }
    }
}

#[test]
fn any_model_exports_and_seated_legs_change_the_mesh() {
    let model = Model::from_json(VARIANT).unwrap();
    let postures = vec![model.neutral()];
    let standing = glb(&HumanExport::new(&model, &postures)).unwrap();
    let seated = glb(&HumanExport {
        body_posture: BodyPosture::Seated,
        ..HumanExport::new(&model, &postures)
    })
    .unwrap();
    assert_ne!(standing, seated);
    let gltf = gltf::Gltf::from_slice(&standing).unwrap();
    let names: Vec<&str> = gltf.document.nodes().filter_map(|n| n.name()).collect();
    for frame in model.frames() {
        assert!(names.contains(&frame.name.as_str()));
    }
    assert!(names.contains(&"r_fingertip_end"));
    let text = usd(&HumanExport::new(&model, &postures)).unwrap();
    assert!(text.contains("r_fingertip_end"));
}

/// Every key lies on or before its row's time k/24 s, by less than a single-precision
/// step (the largest such value): a reader sampling at k/24 in double precision is on the key, not before it (a
/// third of the keys, rounded to the nearest, lay just after, and a STEP channel's reader
/// got the row before: a marker of the wrong visibility, found by an outside review).
#[test]
fn key_times_are_on_or_before_their_rows_time() {
    let model = Model::default_model();
    let postures = vec![model.neutral(); 1000];
    let targets: Vec<MarkedTargets> = (0..1000)
        .map(|k| {
            if k % 2 == 0 {
                vec![(0, [-0.3, 0.1, 0.35])]
            } else {
                Vec::new()
            }
        })
        .collect();
    let bytes = glb(&HumanExport {
        targets: &targets,
        ..HumanExport::new(&model, &postures)
    })
    .unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = gltf.blob.as_deref().unwrap();
    let animation = gltf.document.animations().next().unwrap();
    let mut step_channels = 0;
    for channel in animation.channels() {
        let times: Vec<f32> = channel
            .reader(|_| Some(blob))
            .read_inputs()
            .unwrap()
            .collect();
        assert_eq!(times.len(), 1000);
        for (k, &t) in times.iter().enumerate() {
            // The largest single-precision time not after k/24.
            let exact = k as f64 / 24.0;
            assert!(
                f64::from(t) <= exact && f64::from(t.next_up()) > exact,
                "key {k} at {t}"
            );
        }
        step_channels +=
            usize::from(channel.sampler().interpolation() == gltf::animation::Interpolation::Step);
    }
    assert!(
        step_channels > 0,
        "the markers' visibility is a STEP channel"
    );
}

/// The body node's name is an identifier whatever the model's name (free text): three.js
/// rewrote `weird "model" / v2.0 [x]_body` and found no node of the file's name (found by
/// an outside review).
#[test]
fn the_body_nodes_name_is_an_identifier() {
    let mut file: serde_json::Value =
        serde_json::from_str(&Model::default_model().to_json()).unwrap();
    for (name, body) in [
        (
            "weird \"model\" / v2.0 [x]",
            "weird__model____v2_0__x__body",
        ),
        ("3 dummies", "_3_dummies_body"),
        ("santos30_m50", "santos30_m50_body"),
    ] {
        file["name"] = name.into();
        let model = Model::from_json(&file.to_string()).unwrap();
        let postures = vec![model.neutral()];
        let bytes = glb(&HumanExport::new(&model, &postures)).unwrap();
        let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
        let names: Vec<&str> = gltf.document.nodes().filter_map(|n| n.name()).collect();
        assert!(names.contains(&body), "{name}: {names:?}");
        let skin = gltf.document.skins().next().unwrap();
        assert_eq!(skin.name(), Some(body.replace("_body", "_skin").as_str()));
    }
}

#[test]
fn bad_exports_are_errors() {
    let model = Model::default_model();
    let short = vec![vec![0.0; 29]];
    assert!(glb(&HumanExport::new(&model, &short)).is_err());
    let nan = vec![vec![f64::NAN; 30]];
    let err = usd(&HumanExport::new(&model, &nan)).unwrap_err();
    assert!(err.to_string().contains("spine_1_lateral"), "{err}");
    assert!(glb(&HumanExport::new(&model, &[])).is_err());
}

/// Markers of an effector the model has not, or at no finite point, and a placement that
/// is not rigid or not finite, are errors naming them. The first panicked indexing the
/// effectors (glb, usd and with_human alike); the others wrote null coordinates into the
/// glTF (which its schema refuses) and NaN into the USD (found by an outside review).
#[test]
fn bad_markers_and_placements_are_errors() {
    let model = Model::default_model();
    let postures = vec![model.neutral()];
    let (scene_postures, scene_targets) = paper_postures(&model);
    let scene = glb(&HumanExport {
        targets: &scene_targets,
        ..HumanExport::new(&model, &scene_postures)
    })
    .unwrap();
    // Not rotations: scaled by 2, mirrored, and a turn scaled by 1.001.
    let placed_by = |matrix: nalgebra::Matrix3<f64>| {
        let mut placement = IsometryMatrix3::identity();
        placement.rotation = nalgebra::Rotation3::from_matrix_unchecked(matrix);
        placement
    };
    let turn = *nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.1).matrix();
    let not_rigid = [
        nalgebra::Matrix3::identity() * 2.0,
        nalgebra::Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0)),
        turn * 1.001,
    ];
    let far = reachpose::solve::MAX_TARGET_COORDINATE * 2.0;
    let cases: Vec<(Vec<MarkedTargets>, IsometryMatrix3<f64>, &str)> = vec![
        (
            vec![vec![(7, [0.0; 3])]],
            IsometryMatrix3::identity(),
            "effector 7",
        ),
        (
            vec![vec![(0, [f64::NAN, 0.0, 0.0])]],
            IsometryMatrix3::identity(),
            "\"right_hand\"",
        ),
        (
            vec![vec![(1, [0.0, far, 0.0])]],
            IsometryMatrix3::identity(),
            "\"left_hand\"",
        ),
        (
            Vec::new(),
            Translation3::new(f64::NAN, 0.0, 0.0).into(),
            "placement",
        ),
        (
            Vec::new(),
            Translation3::new(0.0, far, 0.0).into(),
            "placement",
        ),
    ];
    let cases = cases.into_iter().chain(
        not_rigid
            .into_iter()
            .map(|m| (Vec::new(), placed_by(m), "placement")),
    );
    for (targets, placement, named) in cases {
        let export = HumanExport {
            targets: &targets,
            placement,
            ..HumanExport::new(&model, &postures)
        };
        let scene = Scene::from_glb(&scene).unwrap();
        for outcome in [
            glb(&export).map(drop),
            usd(&export).map(drop),
            scene.with_human(&export).map(drop),
        ] {
            let err = outcome.unwrap_err().to_string();
            assert!(err.contains(named), "{named}: {err}");
        }
    }
}

#[test]
fn a_human_posed_into_a_scene_keeps_everything_in_it() {
    // A scene of our own: a posed human file stands in for a cabin, and a human of
    // another model (other joint names) is posed into it.
    let model = Model::default_model();
    let postures = vec![model.neutral()];
    let cabin = glb(&HumanExport::new(&model, &postures)).unwrap();
    let before = gltf::Gltf::from_slice(&cabin).unwrap();
    let scene = Scene::from_glb(&cabin).unwrap();
    let seat = scene.node_world("right_palm").unwrap();
    let second = Model::from_json(VARIANT).unwrap();
    let second_postures = vec![second.neutral()];
    let alone = glb(&HumanExport::new(&second, &second_postures)).unwrap();
    let alone = gltf::Gltf::from_slice(&alone).unwrap();
    let out = scene
        .with_human(&HumanExport {
            placement: seat,
            ..HumanExport::new(&second, &second_postures)
        })
        .unwrap();
    let after = gltf::Gltf::from_slice(&out).unwrap();
    assert_eq!(
        after.document.nodes().count(),
        before.document.nodes().count() + alone.document.nodes().count()
    );
    for (a, b) in before.document.nodes().zip(after.document.nodes()) {
        assert_eq!(a.name(), b.name());
        assert_eq!(a.transform().matrix(), b.transform().matrix());
    }
    assert_eq!(
        after.document.meshes().count(),
        before.document.meshes().count() + alone.document.meshes().count()
    );
    // The second human's root, no frame's, takes a free name: no name is given twice.
    let mut names: Vec<&str> = after.document.nodes().filter_map(|n| n.name()).collect();
    assert!(names.contains(&"reachpose_root_2"), "{names:?}");
    let count = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), count, "a node name given twice");
    assert!(Scene::from_glb(b"not a glb").is_err());
    assert!(Scene::from_glb(&cabin).unwrap().node_world("seat").is_err());
}

#[test]
fn the_shipped_cabin_is_the_generators_output() {
    let shipped = include_bytes!("../../../scenes/vehicle_interior/cabin.glb");
    let generated = reachpose_export::cabin::cabin_glb().unwrap();
    assert!(
        shipped[..] == generated[..],
        "scenes/vehicle_interior/cabin.glb is stale: run \
         `cargo run -p reachpose-export --example vehicle_interior`"
    );
    // The named nodes a driver needs, and the hands reach every grip from the seat.
    let scene = Scene::from_glb(shipped).unwrap();
    let seat = scene.node_world("seat").unwrap();
    let model = Model::default_model();
    for (name, _) in reachpose_export::cabin::grip_points() {
        let grip = scene.node_world(name).unwrap().translation.vector;
        let target = seat.inverse() * nalgebra::Point3::from(grip);
        let hand = if target.x < 0.0 { 0 } else { 1 };
        let problem = Problem::new().with_target(hand, target.coords.into());
        let solution = solve(&model, &problem, &SolveOptions::default()).unwrap();
        assert_eq!(solution.status, reachpose::Status::Converged, "{name}");
    }
}

/// The seated m50 at the shipped cabin's seat rests on it: thighs and pelvis on the
/// cushion and back against the backrest within 5 mm, heels 1 cm above the floor (the
/// seat does not move, and the m95's heels are 1 cm into it; tests/exports holds every
/// body's). The driver had sunk 5.5 cm into the cushion, its heels 3 cm above the floor
/// and its back 3 to 11 cm off a reclined backrest (found by an outside review of renders).
#[test]
fn the_seated_driver_rests_on_the_cabins_seat_and_floor() {
    // The generator's own (the shipped file is checked equal to it).
    let shipped = &reachpose_export::cabin::cabin_glb().unwrap()[..];
    let gltf = gltf::Gltf::from_slice(shipped).unwrap();
    let (document, blob) = (&gltf.document, gltf.blob.as_deref().unwrap());
    let positions_of = |name: &str| -> Vec<[f32; 3]> {
        let node = document.nodes().find(|n| n.name() == Some(name)).unwrap();
        let matrix = node.transform().matrix();
        assert_eq!(local(&node), Matrix4::identity(), "{name}: {matrix:?}");
        node.mesh()
            .unwrap()
            .primitives()
            .flat_map(|p| {
                p.reader(|_| Some(blob))
                    .read_positions()
                    .unwrap()
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let extreme = |points: &[[f32; 3]], axis: usize, highest: bool| {
        let values = points.iter().map(|p| f64::from(p[axis]));
        if highest {
            values.fold(f64::MIN, f64::max)
        } else {
            values.fold(f64::MAX, f64::min)
        }
    };
    let floor_top = extreme(&positions_of("floor"), 1, true);
    let cushion_top = extreme(&positions_of("seat_cushion"), 1, true);
    let backrest_front = extreme(&positions_of("seat_back"), 2, true);

    let model = Model::default_model();
    let seat = Scene::from_glb(shipped)
        .unwrap()
        .node_world("seat")
        .unwrap();
    let body = reachpose::body::body_mesh(&model, BodyPosture::Seated);
    let placed = |part: &reachpose::body::BodyPart| -> Vec<Vector3<f64>> {
        body.positions[part.vertices.start as usize..part.vertices.end as usize]
            .iter()
            .map(|p| seat * Vector3::from(*p) + seat.translation.vector)
            .collect()
    };
    let lowest = |names: &[&str]| {
        body.parts
            .iter()
            .filter(|p| names.iter().any(|n| p.name.ends_with(n)))
            .flat_map(&placed)
            .map(|v| v.y)
            .fold(f64::MAX, f64::min)
    };
    let rearmost = body
        .parts
        .iter()
        .filter(|p| p.name.starts_with("spine_"))
        .flat_map(placed)
        .map(|v| v.z)
        .fold(f64::MAX, f64::min);
    let heels = lowest(&["_shank", "_foot"]) - floor_top;
    let seated_on = lowest(&["pelvis", "_thigh"]) - cushion_top;
    let back = rearmost - backrest_front;
    assert!(
        (0.005..0.015).contains(&heels),
        "heels {heels} m above the floor"
    );
    assert!(
        seated_on.abs() < 0.005,
        "pelvis and thighs {seated_on} m above the cushion"
    );
    assert!(back.abs() < 0.005, "back {back} m in front of the backrest");
}

#[test]
fn every_node_name_is_the_exports_own() {
    // Posed into the cabin, which names its target nodes as the exporter names its
    // markers: the markers take other names, and no name is given twice.
    let model = Model::default_model();
    let cabin = include_bytes!("../../../scenes/vehicle_interior/cabin.glb");
    let scene = Scene::from_glb(cabin).unwrap();
    let seat = scene.node_world("seat").unwrap();
    let (posed, targets) = paper_postures(&model);
    let out = scene
        .with_human(&HumanExport {
            placement: seat,
            targets: &targets[..1],
            ..HumanExport::new(&model, &posed[..1])
        })
        .unwrap();
    let document = gltf::Gltf::from_slice(&out).unwrap().document;
    let mut names: Vec<&str> = document.nodes().filter_map(|n| n.name()).collect();
    assert!(names.contains(&"target_right_hand"), "the cabin's own node");
    assert!(names.contains(&"reachpose_target_right_hand"), "the marker");
    let count = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), count, "a node name given twice");

    // Frames named as the export's root, body and markers: those take free names, and
    // every frame's joint is found by its name (the export was refused).
    let renamed = model
        .to_json()
        .replace("\"spine_1_lateral\"", "\"reachpose_root\"")
        .replace("\"spine_1_flexion\"", "\"reachpose_root_\"")
        .replace("\"right_palm\"", "\"target_right_hand\"")
        .replace("\"left_palm\"", &format!("\"{}_body\"", model.name()));
    let renamed = Model::from_json(&renamed).unwrap();
    let out = glb(&HumanExport {
        targets: &targets[..1],
        ..HumanExport::new(&renamed, &posed[..1])
    })
    .unwrap();
    let document = gltf::Gltf::from_slice(&out).unwrap().document;
    let mut names: Vec<&str> = document.nodes().filter_map(|n| n.name()).collect();
    let worlds = node_worlds(&document);
    let frames = kinematics::frame_transforms(&renamed, &posed[0]);
    for (frame, world) in renamed.frames().iter().zip(&frames) {
        assert_eq!(
            names.iter().filter(|&&n| n == frame.name).count(),
            1,
            "{}",
            frame.name
        );
        assert_close(
            &worlds[&frame.name],
            &world.to_homogeneous(),
            1e-5,
            &frame.name,
        );
    }
    assert!(names.contains(&"reachpose_root__"), "{names:?}");
    let count = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), count, "a node name given twice");
    assert!(usd(&HumanExport::new(&renamed, &posed[..1])).is_ok());

    // A model with a frame named as an effector's end node cannot be exported.
    let clashing = model
        .to_json()
        .replace("\"right_palm\"", "\"right_hand_end\"");
    let clashing = Model::from_json(&clashing).unwrap();
    let err = glb(&HumanExport::new(&clashing, &posed[..1])).unwrap_err();
    assert!(err.to_string().contains("\"right_hand_end\""), "{err}");
    assert!(usd(&HumanExport::new(&clashing, &posed[..1])).is_err());
}

/// A .glb of `json` alone (no binary chunk).
fn glb_of_json(json: &str) -> Vec<u8> {
    let mut chunk = json.as_bytes().to_vec();
    while !chunk.len().is_multiple_of(4) {
        chunk.push(b' ');
    }
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(12 + 8 + chunk.len() as u32).to_le_bytes());
    out.extend_from_slice(&(chunk.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&chunk);
    out
}

/// Node trees that are no trees: a cycle made every world transform above it loop
/// forever (pose-scene hung), and a node listed by two parents was placed under one of
/// them without a word. Both are refused when the scene is read, naming the node.
#[test]
fn a_scene_whose_nodes_are_not_a_tree_is_refused() {
    let cases = [
        (
            r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
                "nodes": [{"name": "seat", "children": [1]},
                          {"name": "target_right_hand", "children": [0]}]}"#,
            "cycle",
        ),
        (
            r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
                "nodes": [{"name": "seat", "children": [0]}]}"#,
            "cycle",
        ),
        (
            r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
                "nodes": [{"name": "seat", "children": [2]}, {"name": "rail", "children": [2]},
                          {"name": "target_right_hand"}]}"#,
            "two parents",
        ),
    ];
    for (json, needle) in cases {
        let err = Scene::from_glb(&glb_of_json(json)).unwrap_err();
        assert!(err.to_string().contains(needle), "{err}");
        assert!(err.to_string().contains("\"seat\""), "{err}");
    }
    // A chain hanging into a cycle names a node of the cycle, not of the chain.
    let tail_into_cycle = r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "tail"}, {"name": "loop_a", "children": [2, 0]},
                  {"name": "loop_b", "children": [1]}]}"#;
    let err = Scene::from_glb(&glb_of_json(tail_into_cycle)).unwrap_err();
    assert!(
        err.to_string().contains("\"loop_a\" is its own ancestor"),
        "{err}"
    );
}

/// A scene that has a node named like one of the human's (a scene posed into before,
/// or a node of its own named `right_palm`): the human's joint would share its name, and
/// consumers find joints by name (the first node of the name is the scene's).
#[test]
fn a_scene_that_already_has_the_humans_node_names_is_refused() {
    let model = Model::default_model();
    let postures = vec![model.neutral()];
    let posed_before = glb(&HumanExport::new(&model, &postures)).unwrap();
    let scene = Scene::from_glb(&posed_before).unwrap();
    let err = scene.check_human_names(&model).unwrap_err();
    assert!(
        err.to_string().contains("frame \"spine_1_lateral\""),
        "{err}"
    );
    let err = scene
        .with_human(&HumanExport::new(&model, &postures))
        .unwrap_err();
    assert!(err.to_string().contains("already has a node"), "{err}");

    let own_palm = glb_of_json(
        r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"name": "right_palm"}]}"#,
    );
    let err = Scene::from_glb(&own_palm)
        .unwrap()
        .check_human_names(&model)
        .unwrap_err();
    assert!(err.to_string().contains("frame \"right_palm\""), "{err}");
}

/// The JSON chunk of a .glb, parsed.
fn json_of_glb(glb: &[u8]) -> serde_json::Value {
    let length = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&glb[20..20 + length]).unwrap()
}

/// A scene's extensions are written back as they were, and the ones it requires (as
/// Blender does KHR_lights_punctual and KHR_texture_transform) or an accessor without a
/// bufferView (Draco's) do not refuse it: pose-scene dropped every extension object (an
/// emissive strength of 7.5 came back as 1.0, the lights were gone) and refused files
/// requiring any.
#[test]
fn a_scenes_extensions_are_kept() {
    let input = r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1, 2, 3]}],
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_emissive_strength", "KHR_texture_transform", "VENDOR_thing", "KHR_draco_mesh_compression"],
        "extensionsRequired": ["KHR_texture_transform", "KHR_draco_mesh_compression"],
        "extensions": {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 40.0}]}, "VENDOR_thing": {"a": [1, 2]}},
        "nodes": [{"name": "seat", "translation": [0.0, 0.5, 0.0]},
                  {"name": "target_right_hand", "translation": [-0.3, 0.7, 0.35]},
                  {"name": "lamp", "extensions": {"KHR_lights_punctual": {"light": 0}, "VENDOR_thing": {"b": true}}},
                  {"name": "dash", "mesh": 0}],
        "materials": [{"name": "glow", "emissiveFactor": [1.0, 1.0, 1.0],
                       "emissiveTexture": {"index": 0, "extensions": {"KHR_texture_transform": {"scale": [2.0, 2.0]}}},
                       "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 7.5}}}],
        "textures": [{"source": 0}], "images": [{"uri": "data:image/png;base64,AAAA", "mimeType": "image/png"}],
        "accessors": [{"componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "material": 0,
                    "extensions": {"KHR_draco_mesh_compression": {"bufferView": 0, "attributes": {"POSITION": 0}}}}]}],
        "buffers": [{"byteLength": 4}], "bufferViews": [{"buffer": 0, "byteLength": 4}]}"#;
    let mut glb = glb_of_json(input);
    // The binary chunk buffer 0 is.
    glb.extend_from_slice(&4u32.to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&[1, 2, 3, 4]);
    let total = glb.len() as u32;
    glb[8..12].copy_from_slice(&total.to_le_bytes());
    let model = Model::default_model();
    let scene = Scene::from_glb(&glb).unwrap();
    let seat = scene.node_world("seat").unwrap();
    let out = scene
        .with_human(&HumanExport {
            placement: seat,
            ..HumanExport::new(&model, &[model.neutral()])
        })
        .unwrap();
    let before: serde_json::Value = serde_json::from_str(input).unwrap();
    let after = json_of_glb(&out);
    for pointer in [
        "/extensions",
        "/extensionsRequired",
        "/nodes/2/extensions",
        "/materials/0/extensions",
        "/materials/0/emissiveTexture/extensions",
        "/meshes/0/primitives/0/extensions",
    ] {
        assert_eq!(after.pointer(pointer), before.pointer(pointer), "{pointer}");
    }
    assert_eq!(after["extensionsUsed"], before["extensionsUsed"]);
}

/// Seat and targets are the posed scene's nodes: a `seat` of another scene of the file
/// seated the human there (7.4 m from its targets), and of two nodes of one name the
/// first was taken without a word. A buffer in a file beside the .glb is refused: the
/// output, written elsewhere, pointed at nothing.
#[test]
fn seat_and_targets_are_the_posed_scenes_own_nodes() {
    let two_scenes = glb_of_json(
        r#"{"asset": {"version": "2.0"}, "scene": 1, "scenes": [{"nodes": [0]}, {"nodes": [1, 2, 3]}],
            "nodes": [{"name": "seat", "translation": [5.0, 5.0, 5.0]},
                      {"name": "seat", "translation": [0.0, 0.5, 0.0]},
                      {"name": "grip"}, {"name": "grip"}]}"#,
    );
    let scene = Scene::from_glb(&two_scenes).unwrap();
    let seat = scene.node_world("seat").unwrap();
    assert!((seat.translation.vector - Vector3::new(0.0, 0.5, 0.0)).norm() < 1e-12);
    let err = scene.node_world_position("grip").unwrap_err();
    assert!(
        err.to_string().contains("2 nodes are named \"grip\""),
        "{err}"
    );
    let other = glb_of_json(
        r#"{"asset": {"version": "2.0"}, "scene": 1, "scenes": [{"nodes": [0]}, {"nodes": [1]}],
            "nodes": [{"name": "dash"}, {"name": "seat"}]}"#,
    );
    let err = Scene::from_glb(&other)
        .unwrap()
        .node_world_position("dash")
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("\"dash\" is not in the scene the human is posed into (scene 1)"),
        "{err}"
    );
    assert!(!err.to_string().contains("not a readable"), "{err}");

    let refused = [
        (
            r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
                "nodes": [{"name": "seat"}], "buffers": [{"byteLength": 4}, {"byteLength": 8, "uri": "extra.bin"}]}"#,
            "buffer 1 refers to an external file",
        ),
        // Buffer 0 is the binary chunk the human's data is appended to: a data: uri there
        // (valid glTF) made an output whose buffer 0 declared the chunk's length for 36 bytes.
        (
            r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
                "nodes": [{"name": "seat"}], "buffers": [{"byteLength": 3, "uri": "data:application/octet-stream;base64,AAAA"}]}"#,
            "buffer 0 is not the .glb's binary chunk",
        ),
    ];
    for (json, needle) in refused {
        let err = Scene::from_glb(&glb_of_json(json)).unwrap_err();
        assert!(err.to_string().contains(needle), "{err}");
    }
    // A texture whose image only an extension gives (EXT_texture_webp without a fallback)
    // is valid glTF, and read.
    let webp = glb_of_json(
        r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"name": "seat"}], "extensionsUsed": ["EXT_texture_webp"], "extensionsRequired": ["EXT_texture_webp"],
            "textures": [{"extensions": {"EXT_texture_webp": {"source": 0}}}],
            "images": [{"uri": "data:image/webp;base64,AAAA", "mimeType": "image/webp"}]}"#,
    );
    assert!(Scene::from_glb(&webp).is_ok());
}

/// A batch row that leaves a hand free hides that hand's marker there (glTF: scale 0,
/// switched by a STEP channel; USD: invisible): it sat on the hanging hand, a red target
/// where there was none.
#[test]
fn a_free_hands_marker_is_hidden_in_its_rows() {
    let model = Model::default_model();
    let (postures, mut targets) = paper_postures(&model);
    targets[0].retain(|(effector, _)| *effector != 0); // row 0: the right hand free
    let export = HumanExport {
        targets: &targets,
        ..HumanExport::new(&model, &postures)
    };
    let bytes = glb(&export).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = gltf.blob.as_deref().unwrap();
    let marker = gltf
        .document
        .nodes()
        .find(|n| n.name() == Some("target_right_hand"))
        .unwrap();
    assert_eq!(
        marker.transform().decomposed().2,
        [0.0; 3],
        "hidden in row 0"
    );
    let other = gltf
        .document
        .nodes()
        .find(|n| n.name() == Some("target_left_hand"))
        .unwrap();
    assert_eq!(other.transform().decomposed().2, [1.0; 3]);
    let animation = gltf.document.animations().next().unwrap();
    let scales: Vec<gltf::animation::Channel> = animation
        .channels()
        .filter(|c| c.target().property() == gltf::animation::Property::Scale)
        .collect();
    assert_eq!(scales.len(), 1, "only the marker that is ever hidden");
    assert_eq!(scales[0].target().node().index(), marker.index());
    assert_eq!(
        scales[0].sampler().interpolation(),
        gltf::animation::Interpolation::Step
    );
    match scales[0].reader(|_| Some(blob)).read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::Scales(s) => {
            assert_eq!(s.collect::<Vec<_>>(), vec![[0.0; 3], [1.0; 3], [1.0; 3]]);
        }
        _ => panic!("not scales"),
    }
    // Where hidden, it waits at the next row's target: it does not slide from the hanging
    // hand to the target between the rows.
    let translation = animation
        .channels()
        .find(|c| {
            c.target().node().index() == marker.index()
                && c.target().property() == gltf::animation::Property::Translation
        })
        .unwrap();
    match translation.reader(|_| Some(blob)).read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::Translations(t) => {
            let t: Vec<[f32; 3]> = t.collect();
            assert_eq!(t[0], t[1], "row 0 (free) holds row 1's target");
            let target = targets[1].iter().find(|(e, _)| *e == 0).unwrap().1;
            assert!((t[1][0] as f64 - target[0]).abs() < 1e-6);
        }
        _ => panic!("not translations"),
    }
    let text = usd(&export).unwrap();
    assert!(
        text.contains("token visibility = \"invisible\"")
            && text.contains("1: \"inherited\"")
            && text.matches("token visibility").count() == 2,
        "one marker with visibility, its default and its samples"
    );
}

/// JSON the typed document has no room for was dropped without a word (unknown
/// top-level properties, extensions on `asset`, on animation samplers and in
/// `accessor.sparse`), though the README promised every entry kept: such a scene is
/// refused, naming the first entry that would be lost. So is an animation of something
/// else than a node (KHR_animation_pointer), which gltf-json refused as "missing field
/// `node`".
#[test]
fn a_scene_entry_that_would_be_lost_is_refused_naming_it() {
    use serde_json::json;
    // A seat, a target and an animation of the target, over 8 bytes of BIN chunk.
    let base = json!({
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "seat"}, {"name": "target_right_hand", "translation": [-0.3, 0.1, 0.35]}],
        "buffers": [{"byteLength": 8}], "bufferViews": [{"buffer": 0, "byteLength": 8}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 1, "type": "SCALAR", "min": [0], "max": [0]},
            {"bufferView": 0, "byteOffset": 4, "componentType": 5126, "count": 1, "type": "SCALAR",
             "normalized": false},
            {"componentType": 5126, "count": 1, "type": "VEC3", "min": [0, 0, 0], "max": [0, 0, 0]}
        ],
        "animations": [{"channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}],
                        "samplers": [{"input": 0, "output": 1}]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 2}, "mode": 4}]}]
    });
    let glb = |json: &serde_json::Value| {
        let mut glb = glb_of_json(&json.to_string());
        glb.extend_from_slice(&8u32.to_le_bytes());
        glb.extend_from_slice(b"BIN\0");
        glb.extend_from_slice(&[0; 8]);
        let total = glb.len() as u32;
        glb[8..12].copy_from_slice(&total.to_le_bytes());
        glb
    };
    // Entries left out as the schema's defaults lose nothing: the base passes.
    Scene::from_glb(&glb(&base)).unwrap();
    let with = |pointer: &str, value: serde_json::Value| {
        let mut json = base.clone();
        *json.pointer_mut(pointer).unwrap() = value;
        json
    };
    let mut top_level = base.clone();
    top_level["EXT_top_level"] = json!({"a": 1});
    let cases = [
        (
            with(
                "/asset",
                json!({"version": "2.0", "extensions": {"EXT_x": {"a": 1}}}),
            ),
            "asset.extensions.EXT_x would be lost",
        ),
        (top_level, "EXT_top_level would be lost"),
        (
            with(
                "/animations/0/samplers/0",
                json!({"input": 0, "output": 1, "extensions": {"EXT_s": {}}}),
            ),
            "animations[0].samplers[0].extensions.EXT_s would be lost",
        ),
        (
            with(
                "/accessors/1",
                json!({"componentType": 5126, "count": 2, "type": "SCALAR",
                       "sparse": {"count": 1, "indices": {"bufferView": 0, "componentType": 5125},
                                  "values": {"bufferView": 0}, "extensions": {"EXT_sp": {"b": 2}}}}),
            ),
            "accessors[1].sparse.extensions.EXT_sp would be lost",
        ),
        (
            with(
                "/animations/0/channels/0/target",
                json!({"path": "pointer",
                       "extensions": {"KHR_animation_pointer": {"pointer": "/nodes/1/translation"}}}),
            ),
            "animations[0].channels[0] animates no node (a KHR_animation_pointer target?)",
        ),
    ];
    for (json, needle) in cases {
        let Err(err) = Scene::from_glb(&glb(&json)) else {
            panic!("accepted: {needle}");
        };
        assert!(err.to_string().contains(needle), "{needle}: {err}");
    }
}

/// A scene without `scenes` got one holding the human only: its own nodes were in no
/// scene, invisible in viewers. The added scene lists every parentless node of the file
/// beside the human's, and a file with scenes but no default one gets scene 0 (the one
/// posed into) as its default.
#[test]
fn a_file_without_scenes_keeps_its_nodes_in_the_scene_made_for_the_human() {
    let model = Model::default_model();
    let postures = vec![model.neutral()];
    let nodes = r#""nodes": [{"name": "seat", "translation": [0.0, 0.5, 0.0]},
                             {"name": "dash", "children": [2]}, {"name": "knob"}]"#;
    for json in [
        format!(r#"{{"asset": {{"version": "2.0"}}, {nodes}}}"#),
        format!(r#"{{"asset": {{"version": "2.0"}}, "scenes": [{{"nodes": [0, 1]}}], {nodes}}}"#),
    ] {
        let scene = Scene::from_glb(&glb_of_json(&json)).unwrap();
        let seat = scene.node_world("seat").unwrap();
        let out = scene
            .with_human(&HumanExport {
                placement: seat,
                ..HumanExport::new(&model, &postures)
            })
            .unwrap();
        let gltf = gltf::Gltf::from_slice(&out).unwrap();
        let worlds = node_worlds(&gltf.document);
        for name in ["seat", "dash", "knob", "reachpose_root", "right_palm"] {
            assert!(
                worlds.contains_key(name),
                "{name} in no default scene: {json}"
            );
        }
        assert_eq!(gltf.document.scenes().count(), 1);
    }
}

/// A zero rotation quaternion normalised to NaN: a seat was then refused as "sheared or
/// mirrored", a target as "x is not a finite number (NaN)", neither naming the node.
#[test]
fn a_node_whose_rotation_is_zero_is_refused_naming_it() {
    let scene = Scene::from_glb(&glb_of_json(
        r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
            "nodes": [{"name": "seat", "rotation": [0, 0, 0, 0]},
                      {"name": "rail", "rotation": [0, 0, 1e-9, 0], "children": [2]},
                      {"name": "target_right_hand", "translation": [-0.3, 0.1, 0.35]}]}"#,
    ))
    .unwrap();
    let err = scene.node_world("seat").unwrap_err().to_string();
    assert!(
        err.contains("node \"seat\"'s rotation [0.0, 0.0, 0.0, 0.0] is no rotation"),
        "{err}"
    );
    let err = scene
        .node_world_position("target_right_hand")
        .unwrap_err()
        .to_string();
    assert!(err.contains("node \"rail\"'s rotation"), "{err}");
}

/// A seat whose rotation is orthonormal only to 1e-4 (accepted so) gave the targets the
/// inverse of that matrix and the root node the quaternion of another: the hands ended
/// 0.03 mm from the scene's target nodes while the solve reported them reached. Both now
/// use the nearest rotation.
#[test]
fn a_nearly_orthonormal_seat_places_hands_on_the_scenes_targets() {
    let model = Model::default_model();
    let rotation = nalgebra::Rotation3::from_euler_angles(0.2, 0.9, -0.4);
    let mut seat = Matrix4::identity();
    seat.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(rotation.matrix());
    seat[(1, 0)] += 9e-5;
    seat[(0, 3)] = 1.0;
    seat[(1, 3)] = 0.5;
    let target = rotation * nalgebra::Point3::new(-0.3, 0.1, 0.35) + Vector3::new(1.0, 0.5, 0.0);
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0, 1]}}],
            "nodes": [{{"name": "seat", "matrix": {:?}}},
                      {{"name": "target_right_hand", "translation": {:?}}}]}}"#,
        seat.as_slice()
            .iter()
            .map(|&v| v as f32)
            .collect::<Vec<_>>(),
        [target.x as f32, target.y as f32, target.z as f32],
    );
    let scene = Scene::from_glb(&glb_of_json(&json)).unwrap();
    let placement = scene.node_world("seat").unwrap();
    let world_target = scene.node_world_position("target_right_hand").unwrap();
    let in_frame0 = placement.inverse() * nalgebra::Point3::from(world_target);
    let problem = Problem::new().with_target(0, in_frame0.coords.into());
    let solution = solve(&model, &problem, &SolveOptions::default()).unwrap();
    assert_eq!(solution.status.as_str(), "converged");
    // The miss the solve reports, as the scene should show it.
    let reported_miss = placement.rotation * (solution.effectors[0].reached - in_frame0.coords);
    let postures = vec![solution.q];
    let out = scene
        .with_human(&HumanExport {
            placement,
            ..HumanExport::new(&model, &postures)
        })
        .unwrap();
    let worlds = node_worlds(&gltf::Gltf::from_slice(&out).unwrap().document);
    let hand = worlds["right_hand_end"]
        .fixed_view::<3, 1>(0, 3)
        .into_owned();
    let target = worlds["target_right_hand"]
        .fixed_view::<3, 1>(0, 3)
        .into_owned();
    let disagreement = (hand - target - reported_miss).norm();
    assert!(
        disagreement < 2e-6,
        "the hand is {disagreement} m from where the solve put it beside the scene's target"
    );
}

/// Per time sample, the quaternions of attribute `declaration`'s samples in a .usda text
/// (each (w, x, y, z)).
fn usd_quaternion_samples(usda: &str, declaration: &str) -> Vec<Vec<[f64; 4]>> {
    let header = format!("{declaration}.timeSamples = {{");
    let start = usda.find(&header).expect("the attribute has time samples") + header.len();
    usda[start..]
        .lines()
        .skip(1)
        .take_while(|line| line.trim() != "}")
        .map(|line| {
            let values = line.split_once(": ").unwrap().1;
            let numbers: Vec<f64> = values
                .split(|c: char| "()[], ".contains(c))
                .filter(|t| !t.is_empty())
                .map(|t| t.parse().unwrap())
                .collect();
            numbers
                .chunks(4)
                .map(|q| [q[0], q[1], q[2], q[3]])
                .collect()
        })
        .collect()
}

/// USD rotations flipped hemisphere between samples where glTF's did not (Blender makes
/// a curve per component, so a flip turned the joint the long way round between two
/// rows): both writers take the rotations, kept continuous, from the skeleton.
#[test]
fn usd_rotations_stay_in_one_hemisphere_between_samples() {
    let model = Model::default_model();
    // Every DOF swept from its lower to its upper limit.
    let mut postures = Vec::new();
    for (d, dof) in model.dofs().iter().enumerate() {
        for step in 0..=12 {
            let mut q = model.neutral();
            q[d] = dof.lower + (dof.upper - dof.lower) * step as f64 / 12.0;
            postures.push(q);
        }
    }
    let text = usd(&HumanExport::new(&model, &postures)).unwrap();
    let samples = usd_quaternion_samples(&text, "quatf[] rotations");
    assert_eq!(samples.len(), postures.len());
    for k in 1..samples.len() {
        for (j, (q, p)) in samples[k].iter().zip(&samples[k - 1]).enumerate() {
            let dot: f64 = q.iter().zip(p).map(|(a, b)| a * b).sum();
            assert!(
                dot >= 0.0,
                "joint {j} flips between samples {} and {k}",
                k - 1
            );
        }
    }
}

/// The numbers of attribute `attribute`'s line in the prim that `prim` (its `def` line)
/// opens, in a .usda text.
fn usd_numbers(usda: &str, prim: &str, attribute: &str) -> Vec<f64> {
    let start = usda.find(prim).expect("the prim is there");
    let line = usda[start..]
        .lines()
        .take_while(|line| !line.starts_with("    }"))
        .find(|line| line.trim_start().starts_with(attribute))
        .unwrap_or_else(|| panic!("{prim} has no {attribute}"));
    line.split_once(" = ")
        .unwrap()
        .1
        .split(|c: char| "()[], ".contains(c))
        .filter(|t| !t.is_empty())
        .map(|t| t.parse().unwrap())
        .collect()
}

/// The marker spheres had no extent (the schema's fallback is that of a 1 m sphere,
/// where theirs are 15 mm) and the body mesh none: a viewer framed or culled by wrong
/// boxes. Both are authored: ±radius, and the bind pose's bounds.
#[test]
fn usd_spheres_and_body_have_their_extent() {
    let model = Model::default_model();
    let (postures, targets) = paper_postures(&model);
    let text = usd(&HumanExport {
        targets: &targets,
        ..HumanExport::new(&model, &postures)
    })
    .unwrap();
    let r = 0.015;
    for marker in ["target_right_hand", "target_left_hand"] {
        let extent = usd_numbers(
            &text,
            &format!("def Sphere \"{marker}\""),
            "float3[] extent",
        );
        assert_eq!(extent, [-r, -r, -r, r, r, r], "{marker}");
    }
    let extent = usd_numbers(&text, "def Mesh \"Body\"", "float3[] extent");
    let points = usd_numbers(&text, "def Mesh \"Body\"", "point3f[] points");
    for c in 0..3 {
        let values = points.iter().skip(c).step_by(3);
        let lower = values.clone().fold(f64::INFINITY, |m, &v| m.min(v));
        let upper = values.fold(f64::NEG_INFINITY, |m, &v| m.max(v));
        assert_eq!([extent[c], extent[3 + c]], [lower, upper], "axis {c}");
    }
}

/// glTF's JOINTS_0 indices are 16-bit: a model of more joints had its indices wrapped
/// past 65,535 (skinning vertices to the wrong joints without a word). It is refused.
#[test]
fn a_model_of_more_joints_than_joints_0_holds_is_refused() {
    let mut document: serde_json::Value =
        serde_json::from_str(&Model::default_model().to_json()).unwrap();
    let end_points = document["end_effectors"].as_array().unwrap().len();
    let frames = document["frames"].as_array_mut().unwrap();
    let parent = frames[0]["name"].clone();
    // Joints: the root, one per frame, one per end point; 65,536 fit, one more is made.
    let extra = 65_536 - end_points - frames.len();
    for k in 0..extra {
        frames.push(serde_json::json!({
            "name": format!("extra_{k}"), "parent": parent,
            "fixed": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            "theta": 0.0, "d": 0.0, "a": 0.0, "alpha": 0.0, "dof": null
        }));
    }
    let model = Model::from_json(&document.to_string()).unwrap();
    let postures = vec![model.neutral()];
    let Err(err) = glb(&HumanExport::new(&model, &postures)) else {
        panic!("exported");
    };
    assert!(
        err.to_string().contains("would export 65537 joints"),
        "{err}"
    );
}
