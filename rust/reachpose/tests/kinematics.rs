//! Forward kinematics and Jacobians.

use std::f64::consts::FRAC_PI_2;

use nalgebra::Vector3;
use reachpose::Model;
use reachpose::kinematics::{self, Workspace, effector_jacobians, forward_kinematics};
use reachpose::model::{DofSpec, EffectorSpec, FrameSpec, MODEL_FORMAT, ModelFile};
use reachpose::sampling::Lcg;

const VARIANT: &str = include_str!("data/variant.json");

fn dof(name: &str) -> DofSpec {
    DofSpec {
        name: name.into(),
        lower: -3.0,
        upper: 3.0,
        neutral: 0.0,
        weight_neg: 1.0,
        weight_pos: 1.0,
    }
}

/// Two revolute joints, a fixed transform and a jointless frame, an effector off its
/// frame's origin.
fn tiny_chain() -> Model {
    let rot_x_90 = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let lifted = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 1.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let frame = |name: &str, parent: Option<&str>, fixed, dh: [f64; 4], dof| FrameSpec {
        name: name.into(),
        parent: parent.map(Into::into),
        fixed,
        theta: dh[0],
        d: dh[1],
        a: dh[2],
        alpha: dh[3],
        dof,
    };
    Model::compile(&ModelFile {
        format: MODEL_FORMAT.into(),
        name: "tiny".into(),
        description: String::new(),
        dofs: vec![dof("a0"), dof("a1")],
        frames: vec![
            frame("base", None, Some(lifted), [0.0, 0.0, 0.5, 0.0], Some(0)),
            frame(
                "link",
                Some("base"),
                None,
                [FRAC_PI_2, 0.1, 0.3, FRAC_PI_2],
                Some(1),
            ),
            frame(
                "tip",
                Some("link"),
                Some(rot_x_90),
                [0.0, 0.2, 0.0, 0.0],
                None,
            ),
        ],
        end_effectors: vec![EffectorSpec {
            name: "tip_point".into(),
            frame: "tip".into(),
            point: [0.05, 0.0, 0.0],
        }],
    })
    .unwrap()
}

#[test]
fn tiny_chain_matches_a_hand_computation() {
    let model = tiny_chain();
    for (a0, a1) in [(0.0, 0.0), (0.3, -0.7), (-1.2, 2.0)] {
        let tip = kinematics::effector_positions(&model, &[a0, a1])[0];
        // base: lifted 1 along y, turns a0 about z, link 0.5 along x.
        // link: turns pi/2 + a1 more about z, 0.1 along z, 0.3 along x, then x by 90 deg:
        //   its y axis is world z. tip: the fixed x-rotation maps its z to -y of link,
        //   i.e. world -z; 0.2 along it; the point 0.05 along x (unchanged by it).
        let phi = a0 + a1 + FRAC_PI_2;
        let expected = Vector3::new(
            0.5 * a0.cos() + 0.35 * phi.cos(),
            1.0 + 0.5 * a0.sin() + 0.35 * phi.sin(),
            0.1 - 0.2,
        );
        assert!((tip - expected).norm() < 1e-12, "{tip} vs {expected}");
    }
}

/// Central differences of every effector position against the analytic Jacobians.
fn check_jacobians(model: &Model, q: &[f64]) {
    let mut ws = Workspace::new(model);
    forward_kinematics(model, &mut ws, q);
    effector_jacobians(model, &mut ws);
    let h = 1e-6;
    for k in 0..model.dof_count() {
        let mut plus = q.to_vec();
        let mut minus = q.to_vec();
        plus[k] += h;
        minus[k] -= h;
        let p = kinematics::effector_positions(model, &plus);
        let m = kinematics::effector_positions(model, &minus);
        for e in 0..model.effector_count() {
            let numeric = (p[e] - m[e]) / (2.0 * h);
            let analytic = ws.jacobian(e).column(k);
            assert!(
                (numeric - analytic).norm() < 1e-7,
                "{} effector {} dof {}: {numeric} vs {analytic}",
                model.name(),
                model.effectors()[e].name,
                model.dofs()[k].name
            );
        }
    }
}

#[test]
fn jacobians_match_finite_differences() {
    let mut rng = Lcg(11);
    check_jacobians(&tiny_chain(), &[0.4, -0.9]);
    for model in [
        Model::default_model(),
        Model::builtin("f05").unwrap(),
        Model::from_json(VARIANT).unwrap(),
    ] {
        check_jacobians(&model, &model.neutral());
        for _ in 0..10 {
            let q = rng.posture(&model);
            check_jacobians(&model, &q);
        }
    }
}

#[test]
fn jacobian_columns_outside_an_effectors_chain_are_zero() {
    let model = Model::default_model();
    let mut ws = Workspace::new(&model);
    let mut rng = Lcg(3);
    let q = rng.posture(&model);
    forward_kinematics(&model, &mut ws, &q);
    effector_jacobians(&model, &mut ws);
    let right = model.effector_index("right_hand").unwrap();
    let left_elbow = model.dof_index("left_elbow_flexion").unwrap();
    assert_eq!(ws.jacobian(right).column(left_elbow).norm(), 0.0);
    assert_eq!(model.effectors()[right].support.len(), 21);
}

#[test]
fn neutral_posture_stands_with_arms_at_the_sides() {
    for name in Model::builtin_names() {
        let model = Model::builtin(name).unwrap();
        let mut ws = Workspace::new(&model);
        forward_kinematics(&model, &mut ws, &model.neutral());
        for (side, sign) in [("right", -1.0), ("left", 1.0)] {
            let hand =
                *ws.effector_position(model.effector_index(&format!("{side}_hand")).unwrap());
            let shoulder = ws.frame_transforms()
                [model.frame_index(&format!("{side}_shoulder")).unwrap()]
            .translation
            .vector;
            // Shoulders at the side of the body, above the lumbosacral joint.
            assert!(
                sign * shoulder.x > 0.1 && shoulder.y > 0.3,
                "{name} {side} {shoulder}"
            );
            // The hand hangs straight below the shoulder, an arm's length down.
            assert!((hand.x - shoulder.x).abs() < 1e-9, "{name} {side} {hand}");
            assert!((hand.z - shoulder.z).abs() < 1e-9);
            let arm = shoulder.y - hand.y;
            assert!(arm > 0.5 && arm < 0.75, "{name} {side} arm {arm}");
            // Below the lumbosacral joint: hands at the thighs.
            assert!(hand.y < 0.0);
        }
        // The spine is upright: the top of the thorax straight above frame 0.
        let top = ws.frame_transforms()[model.frame_index("spine_4_twist").unwrap()];
        assert!(top.translation.x.abs() < 1e-12 && top.translation.z.abs() < 1e-12);
        assert!(top.translation.y > 0.4);
    }
}

#[test]
fn joint_signs_are_the_anatomical_ones() {
    let model = Model::default_model();
    let hands = |changes: &[(&str, f64)]| {
        let mut q = model.neutral();
        for (name, value) in changes {
            q[model.dof_index(name).unwrap()] = *value;
        }
        kinematics::effector_positions(&model, &q)
    };
    let rest = hands(&[]);
    let (r, l) = (0, 1);
    let moved = |changes: &[(&str, f64)], hand: usize| hands(changes)[hand] - rest[hand];
    let shoulder = model.frame_index("right_shoulder").unwrap();
    let shoulder_moved = |name: &str, value: f64| {
        let mut q = model.neutral();
        q[model.dof_index(name).unwrap()] = value;
        let at = |q: &[f64]| {
            kinematics::frame_transforms(&model, q)[shoulder]
                .translation
                .vector
        };
        at(&q) - at(&model.neutral())
    };

    // Flexion (+) is forward, extension (-) backward: spine and shoulders. (The hanging
    // hands are below the spine joints, so the shoulder shows the spine's motion.)
    for joint in 1..=4 {
        assert!(shoulder_moved(&format!("spine_{joint}_flexion"), 0.2).z > 0.0);
        assert!(shoulder_moved(&format!("spine_{joint}_flexion"), -0.1).z < 0.0);
        // Lateral bend (+) to the right, twist (+) to the left (right shoulder forward).
        assert!(shoulder_moved(&format!("spine_{joint}_lateral"), 0.1).x < 0.0);
        assert!(shoulder_moved(&format!("spine_{joint}_twist"), 0.1).z > 0.0);
    }
    assert!(moved(&[("right_shoulder_flexion", 0.5)], r).z > 0.0);
    assert!(moved(&[("left_shoulder_flexion", 0.5)], l).z > 0.0);
    // Abduction (+) takes each arm out to its own side.
    assert!(moved(&[("right_shoulder_abduction", 0.5)], r).x < 0.0);
    assert!(moved(&[("left_shoulder_abduction", 0.5)], l).x > 0.0);
    // Clavicle elevation (+) lifts the hand; protraction (+) brings it forward.
    assert!(moved(&[("right_clavicle_elevation", 0.3)], r).y > 0.0);
    assert!(moved(&[("left_clavicle_elevation", 0.3)], l).y > 0.0);
    assert!(moved(&[("right_clavicle_protraction", 0.2)], r).z > 0.0);
    assert!(moved(&[("left_clavicle_protraction", 0.2)], l).z > 0.0);
    // Elbow flexion (+) brings the hand forward and up.
    let bent = moved(&[("right_elbow_flexion", 1.0)], r);
    assert!(bent.z > 0.0 && bent.y > 0.0);
    // Shoulder rotation and forearm pronation turn about the hanging arm: the hand's
    // centre stays put.
    assert!(moved(&[("right_shoulder_rotation", 0.7)], r).norm() < 1e-9);
    assert!(moved(&[("left_forearm_pronation", 0.7)], l).norm() < 1e-9);
}

#[test]
fn frame_transforms_are_rigid() {
    let model = Model::from_json(VARIANT).unwrap();
    let mut rng = Lcg(5);
    let q = rng.posture(&model);
    for t in kinematics::frame_transforms(&model, &q) {
        let r = t.rotation.matrix();
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).amax() < 1e-9);
        assert!((r.determinant() - 1.0).abs() < 1e-9);
    }
}

#[test]
fn frame_transforms_are_the_products_of_the_dh_matrices() {
    // forward_kinematics applies the z and x rotations column by column; this is the
    // plain product parent * fixed * Rz(theta + q) Tz(d) Tx(a) Rx(alpha).
    for model in [Model::from_json(VARIANT).unwrap(), tiny_chain()] {
        let mut rng = Lcg(11);
        for _ in 0..20 {
            let q = rng.posture(&model);
            let fast = kinematics::frame_transforms(&model, &q);
            let mut plain: Vec<nalgebra::IsometryMatrix3<f64>> = Vec::new();
            for frame in model.frames() {
                let joint = frame.dof.map_or(0.0, |dof| q[dof]);
                let local = frame.fixed * frame.dh.transform(joint);
                plain.push(match frame.parent {
                    Some(parent) => plain[parent] * local,
                    None => local,
                });
            }
            for (a, b) in fast.iter().zip(&plain) {
                assert!((a.to_homogeneous() - b.to_homogeneous()).amax() < 1e-12);
            }
        }
    }
}
