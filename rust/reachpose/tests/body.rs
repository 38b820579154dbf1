//! The body mesh: well-formed, closed, skinned to real frames, following the posture.

use std::collections::HashMap;

use reachpose::body::{BodyPosture, body_mesh};
use reachpose::sampling::Lcg;
use reachpose::{Model, kinematics};

const VARIANT: &str = include_str!("data/variant.json");

fn models() -> Vec<Model> {
    vec![
        Model::default_model(),
        Model::builtin("f05").unwrap(),
        Model::from_json(VARIANT).unwrap(),
    ]
}

#[test]
fn meshes_are_well_formed_and_closed() {
    for model in models() {
        for posture in [BodyPosture::Standing, BodyPosture::Seated] {
            let mesh = body_mesh(&model, posture);
            let n = mesh.positions.len();
            assert!(n > 1000);
            assert_eq!(mesh.normals.len(), n);
            assert_eq!(mesh.vertex_frames.len(), n);
            for frame in mesh.vertex_frames.iter().flatten() {
                assert!(*frame < model.frame_count());
            }
            for normal in &mesh.normals {
                let length = normal.iter().map(|c| c * c).sum::<f64>().sqrt();
                assert!((length - 1.0).abs() < 1e-9);
            }
            // Every edge of every triangle is shared with exactly one other triangle
            // traversing it the other way: closed, consistently wound surfaces.
            let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
            for t in &mesh.triangles {
                assert!(t.iter().all(|&v| (v as usize) < n));
                let area = triangle_area(&mesh.positions, t);
                assert!(area > 1e-10, "degenerate triangle {t:?}");
                for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                    *edges.entry((a, b)).or_default() += 1;
                    *edges.entry((b, a)).or_default() -= 1;
                }
            }
            assert!(edges.values().all(|&c| c == 0), "open or inconsistent mesh");
            // Parts cover the vertices in order, each with one frame.
            let mut next = 0;
            for part in &mesh.parts {
                assert_eq!(part.vertices.start, next);
                next = part.vertices.end;
                for v in part.vertices.clone() {
                    assert_eq!(mesh.vertex_frames[v as usize], part.frame);
                }
            }
            assert_eq!(next as usize, n);
        }
    }
}

#[test]
fn normals_point_outward() {
    let model = Model::default_model();
    let mesh = body_mesh(&model, BodyPosture::Standing);
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|v| nalgebra::Vector3::from(mesh.positions[v as usize]));
        let face = (b - a).cross(&(c - a));
        let normal = nalgebra::Vector3::from(mesh.normals[t[0] as usize]);
        assert!(face.dot(&normal) > 0.0, "triangle {t:?} winds inward");
    }
}

#[test]
fn the_body_follows_the_posture() {
    let model = Model::default_model();
    let mesh = body_mesh(&model, BodyPosture::Standing);
    // At neutral nothing moves.
    let at_rest = mesh.posed_positions(&model, &model.neutral());
    let largest = at_rest
        .iter()
        .zip(&mesh.positions)
        .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
        .fold(0.0, f64::max);
    assert!(largest < 1e-12, "{largest}");
    let mut rng = Lcg(17);
    let q = rng.posture(&model);
    let posed = mesh.posed_positions(&model, &q);
    let hands = kinematics::effector_positions(&model, &q);
    for (e, effector) in model.effectors().iter().enumerate() {
        // The hand's capsule ends at the palm centre: some vertex of it lies within its
        // radius of the effector in any posture.
        let nearest = mesh
            .parts
            .iter()
            .filter(|p| p.frame == Some(effector.frame))
            .flat_map(|p| p.vertices.clone())
            .map(|v| (nalgebra::Vector3::from(posed[v as usize]) - hands[e]).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 0.06, "{}: {nearest}", effector.name);
    }
    // Legs and pelvis never move.
    for (v, frame) in mesh.vertex_frames.iter().enumerate() {
        if frame.is_none() {
            assert_eq!(posed[v], mesh.positions[v]);
        }
    }
}

#[test]
fn a_standing_body_reaches_the_floor_and_a_seated_one_does_not() {
    let model = Model::default_model();
    let lowest = |posture| {
        body_mesh(&model, posture)
            .positions
            .iter()
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min)
    };
    // m50's lumbosacral joint is about 0.57 of 1.756 m above the floor.
    let standing = lowest(BodyPosture::Standing);
    assert!((-1.08..-0.92).contains(&standing), "{standing}");
    assert!(lowest(BodyPosture::Seated) > standing + 0.3);
    // Seated as a driver: the feet on a car's floor, about 0.3 m below the H-point (the
    // hip joint, 0.04 of stature below frame 0); the shanks hung straight down had put
    // them 17 cm through the shipped cabin's floor.
    let hip = -0.04 * 1.756;
    let heels = lowest(BodyPosture::Seated) - hip;
    assert!((-0.30..-0.24).contains(&heels), "{heels}");
    // And the head is the highest part, about 0.43 of stature above frame 0.
    let mesh = body_mesh(&model, BodyPosture::Standing);
    let highest = mesh.positions.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
    assert!((0.65..0.85).contains(&highest), "{highest}");
}

fn triangle_area(positions: &[[f64; 3]], t: &[u32; 3]) -> f64 {
    let [a, b, c] = t.map(|v| nalgebra::Vector3::from(positions[v as usize]));
    0.5 * (b - a).cross(&(c - a)).norm()
}

/// The head follows the top of the trunk, also on a model whose effectors lie on one
/// chain: with one hand, every frame of that hand's chain had counted as the trunk, and
/// the head was skinned to the palm (found by an outside review). A serial chain, which
/// has no trunk, gets no head.
#[test]
fn the_head_sits_on_the_trunk_whatever_the_effectors() {
    let head_frame = |model: &Model| {
        let mesh = body_mesh(model, BodyPosture::Standing);
        mesh.parts
            .iter()
            .find(|p| p.name == "head")
            .map(|p| model.frames()[p.frame.unwrap()].name.clone())
    };
    let m50 = Model::default_model();
    let both = head_frame(&m50).unwrap();
    assert!(both.starts_with("spine_"), "{both}");
    for keep in ["right_hand", "left_hand"] {
        let mut file = m50.to_file();
        file.end_effectors.retain(|e| e.name == keep);
        let one_hand = Model::compile(&file).unwrap();
        assert_eq!(
            head_frame(&one_hand).as_deref(),
            Some(both.as_str()),
            "{keep} only"
        );
        // And every part is as on the two-handed body (the arm a limb, not trunk-thick;
        // the stature from the trunk's height), less the free hand's fingers and thumb.
        let one = body_mesh(&one_hand, BodyPosture::Standing);
        let two = body_mesh(&m50, BodyPosture::Standing);
        for part in &one.parts {
            let same = two.parts.iter().find(|p| p.name == part.name).unwrap();
            let range = |p: &reachpose::body::BodyPart, m: &reachpose::body::BodyMesh| {
                m.positions[p.vertices.start as usize..p.vertices.end as usize].to_vec()
            };
            assert_eq!(range(part, &one), range(same, &two), "{}", part.name);
        }
        // The free hand has neither fingers nor thumb.
        assert_eq!(one.parts.len() + 2, two.parts.len());
    }
    // Two fingertips on fixed frames under the right palm, no left hand: the effectors
    // part at the palm, but not into limbs (found reviewing the change: the head was on
    // the palm again).
    let mut file = m50.to_file();
    file.end_effectors.clear();
    for (name, x) in [("index_tip", 0.02), ("thumb_tip", -0.02)] {
        let mut fixed = reachpose::model::IDENTITY_ROWS;
        fixed[0][3] = x;
        fixed[1][3] = -0.08;
        file.frames.push(reachpose::model::FrameSpec {
            name: name.into(),
            parent: Some("right_palm".into()),
            fixed: Some(fixed),
            theta: 0.0,
            d: 0.0,
            a: 0.0,
            alpha: 0.0,
            dof: None,
        });
        file.end_effectors.push(reachpose::model::EffectorSpec {
            name: name.into(),
            frame: name.into(),
            point: [0.0, 0.0, 0.0],
        });
    }
    let fingertips = Model::compile(&file).unwrap();
    assert_eq!(
        head_frame(&fingertips).as_deref(),
        Some(both.as_str()),
        "fingertips"
    );
    // Limbs are told by their reach beyond the branch relative to the trunk's, not in
    // metres: the same on a body four times as large (fingertips 0.32 m beyond the palm)
    // and on one of 0.4 m.
    for k in [4.0, 0.4 / 1.756] {
        let scaled_body = Model::compile(&scaled(&file, k)).unwrap();
        assert_eq!(
            head_frame(&scaled_body).as_deref(),
            Some(both.as_str()),
            "fingertips on a body scaled by {k}"
        );
    }
    let arm = r#"{"format": "reachpose-model/1", "name": "arm",
        "dofs": [
          {"name": "shoulder", "lower": -3, "upper": 3, "neutral": 0, "weight_neg": 1, "weight_pos": 1},
          {"name": "elbow", "lower": 0, "upper": 2.5, "neutral": 0.3, "weight_neg": 1, "weight_pos": 1}],
        "frames": [
          {"name": "upper_arm", "parent": null, "theta": 0, "d": 0, "a": 0.3, "alpha": 0, "dof": 0},
          {"name": "forearm", "parent": "upper_arm", "theta": 0, "d": 0, "a": 0.25, "alpha": 0, "dof": 1}],
        "end_effectors": [{"name": "hand", "frame": "forearm", "point": [0, 0, 0]}]}"#;
    assert_eq!(head_frame(&Model::from_json(arm).unwrap()), None);
}

/// The parts of `mesh` by name, each its vertices' positions.
fn parts_by_name(mesh: &reachpose::body::BodyMesh) -> HashMap<String, Vec<[f64; 3]>> {
    mesh.parts
        .iter()
        .map(|p| {
            let range = p.vertices.start as usize..p.vertices.end as usize;
            (p.name.clone(), mesh.positions[range].to_vec())
        })
        .collect()
}

/// Whether part `name` belongs to m50's left arm (its legs are unposed parts: `left_thigh`, ...).
fn of_the_left_arm(name: &str) -> bool {
    name.starts_with("left_") && !["left_thigh", "left_shank", "left_foot"].contains(&name)
}

fn lowest_and_highest(mesh: &reachpose::body::BodyMesh) -> (f64, f64) {
    let heights = mesh.positions.iter().map(|p| p[1]);
    (
        heights.clone().fold(f64::INFINITY, f64::min),
        heights.fold(f64::NEG_INFINITY, f64::max),
    )
}

/// The paper's single-arm body, m50 without its left arm, is a serial chain: it had no
/// trunk (no branching frame), so no head and a spine of limb-thin capsules, and legs for
/// a 1.2 m person (found by an outside review). It is m50's body less the left arm.
#[test]
fn a_one_armed_body_has_the_trunk_head_and_legs_of_the_two_armed_one() {
    let m50 = Model::default_model();
    let mut file = m50.to_file();
    let kept: Vec<usize> = (0..file.dofs.len())
        .filter(|&i| !file.dofs[i].name.starts_with("left_"))
        .collect();
    file.frames.retain(|f| !f.name.starts_with("left_"));
    for frame in &mut file.frames {
        frame.dof = frame
            .dof
            .map(|d| kept.iter().position(|&k| k == d).unwrap());
    }
    file.dofs.retain(|d| !d.name.starts_with("left_"));
    file.end_effectors.retain(|e| e.name == "right_hand");
    let one_armed = Model::compile(&file).unwrap();
    assert_eq!(one_armed.dof_count(), 21);
    let one = parts_by_name(&body_mesh(&one_armed, BodyPosture::Standing));
    let two = parts_by_name(&body_mesh(&m50, BodyPosture::Standing));
    let expected: Vec<&String> = two.keys().filter(|n| !of_the_left_arm(n)).collect();
    assert_eq!(one.len(), expected.len(), "{:?}", one.keys());
    for name in expected {
        assert_eq!(one.get(name), Some(&two[name]), "{name}");
    }
    // With the arm raised overhead at neutral, the arm is still no trunk: the highest frame
    // had been its forearm, and the figure a trunk-thick arm 3.4 m tall (found by a
    // review of the change). The trunk, head and legs stay those of the arm hanging.
    for (dof, raised) in [
        ("right_shoulder_flexion", 3.05),
        ("right_shoulder_abduction", 2.97),
    ] {
        let mut raised_file = file.clone();
        raised_file
            .dofs
            .iter_mut()
            .find(|d| d.name == dof)
            .unwrap()
            .neutral = raised;
        let raised_arm = parts_by_name(&body_mesh(
            &Model::compile(&raised_file).unwrap(),
            BodyPosture::Standing,
        ));
        for (name, positions) in &one {
            if !name.starts_with("right_")
                || name.ends_with("_thigh")
                || name.ends_with("_shank")
                || name.ends_with("_foot")
            {
                assert_eq!(raised_arm.get(name), Some(positions), "{dof}: {name}");
            }
        }
    }
}

/// Limbs were told by their elbows, found from the hand's line at neutral: a wrist resting
/// bent by 1 rad hid its elbow, and the body lost its head and its trunk's girth and stood
/// 32 cm shorter (found by an outside review). Only that arm's parts change now.
#[test]
fn a_wrist_resting_bent_changes_only_its_arm() {
    let m50 = Model::default_model();
    let mut file = m50.to_file();
    let wrist = file
        .dofs
        .iter_mut()
        .find(|d| d.name == "left_wrist_flexion")
        .unwrap();
    wrist.neutral = wrist.upper;
    assert!(wrist.neutral > 1.0);
    let bent = parts_by_name(&body_mesh(
        &Model::compile(&file).unwrap(),
        BodyPosture::Standing,
    ));
    let straight = parts_by_name(&body_mesh(&m50, BodyPosture::Standing));
    assert_eq!(bent.len(), straight.len());
    for (name, positions) in &straight {
        if !of_the_left_arm(name) {
            assert_eq!(bent.get(name), Some(positions), "{name}");
        }
    }
}

/// The stature had been clamped to 1.2-2.2 m, so a 1 m child stood on an adult's legs,
/// its hands at its hips (found by an outside review). Scaled, the body scales with it.
#[test]
fn a_body_scaled_to_a_child_or_a_giant_is_scaled_whole() {
    let m50 = Model::default_model();
    let (low, high) = lowest_and_highest(&body_mesh(&m50, BodyPosture::Standing));
    // (An absolute lowest trunk of 0.1 m had taken the head off a body of 0.33 m.)
    for stature in [0.33, 1.0, 2.6] {
        let k = stature / 1.756;
        let model = Model::compile(&scaled(&m50.to_file(), k)).unwrap();
        let scaled = body_mesh(&model, BodyPosture::Standing);
        let (scaled_low, scaled_high) = lowest_and_highest(&scaled);
        // The legs and the head are proportions of stature (the limbs' girth is not).
        assert!(
            (scaled_low - k * low).abs() < 1e-9,
            "{stature}: {scaled_low}"
        );
        assert!(
            (scaled_high - k * high).abs() < 1e-9,
            "{stature}: {scaled_high}"
        );
    }
}

/// `file` with every length multiplied by `k`.
fn scaled(file: &reachpose::model::ModelFile, k: f64) -> reachpose::model::ModelFile {
    let mut file = file.clone();
    for frame in &mut file.frames {
        frame.d *= k;
        frame.a *= k;
        if let Some(fixed) = &mut frame.fixed {
            for row in fixed.iter_mut().take(3) {
                row[3] *= k;
            }
        }
    }
    for effector in &mut file.end_effectors {
        effector.point = effector.point.map(|v| v * k);
    }
    file
}

/// Each hand has a thumb on its forward side at neutral (standing, arms at the sides,
/// thumbs forward), skinned to the palm's frame, so that the forearm's turn shows: the
/// fingers alone looked the same from every side (found by an outside review of renders).
/// Turned, it turns with the hand.
#[test]
fn each_hand_has_a_thumb_forward_at_neutral_that_turns_with_the_hand() {
    let model = Model::default_model();
    let mesh = body_mesh(&model, BodyPosture::Standing);
    for effector in model.effectors() {
        let thumb = mesh
            .parts
            .iter()
            .find(|p| p.name == format!("{}_thumb", effector.name))
            .unwrap();
        assert_eq!(thumb.frame, Some(effector.frame));
        let fingers = mesh
            .parts
            .iter()
            .find(|p| p.name == format!("{}_fingers", effector.name))
            .unwrap();
        let centre = |part: &reachpose::body::BodyPart, positions: &[[f64; 3]]| {
            let range = part.vertices.start as usize..part.vertices.end as usize;
            let n = range.len() as f64;
            positions[range]
                .iter()
                .fold(nalgebra::Vector3::zeros(), |s, p| {
                    s + nalgebra::Vector3::from(*p)
                })
                / n
        };
        let ahead = centre(thumb, &mesh.positions) - centre(fingers, &mesh.positions);
        assert!(ahead.z > 0.02, "{}: {ahead:?}", effector.name);
        // Pronated by the forearm's DOF, the thumb swings about the forearm.
        let forearm = model
            .dofs()
            .iter()
            .position(|d| {
                d.name
                    == format!(
                        "{}_forearm_pronation",
                        &effector.name[..effector.name.len() - 5]
                    )
            })
            .unwrap();
        let mut q = model.neutral();
        q[forearm] = model.dofs()[forearm].upper;
        let posed = mesh.posed_positions(&model, &q);
        let turned = centre(thumb, &posed) - centre(fingers, &posed);
        assert!(turned.z < ahead.z - 0.01, "{}: {turned:?}", effector.name);
    }
}
