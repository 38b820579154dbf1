//! USD (.usda, UsdSkel) of a posed, skinned human.
//!
//! Written as text: no maintained Rust USD library writes UsdSkel, and .usda is a
//! documented, stable text format that pxr (usd-core) reads back in the tests.
//! SkelRoot > Skeleton (joints as paths of frame names, bind and rest transforms) >
//! SkelAnimation (one time sample per posture, 24 per second) and the body mesh bound with
//! SkelBindingAPI. USD matrices use row vectors: a transform is written transposed.

use nalgebra::IsometryMatrix3;
use reachpose::body::body_mesh;

use crate::skeleton::Skeleton;
use crate::{FPS, HumanExport};

const ROOT_PRIM: &str = "Human";

/// The .usda text of `export` (validated by the caller).
pub(crate) fn usda(export: &HumanExport) -> String {
    let skeleton = Skeleton::new(export.model, export.postures);
    let mut out = layer_header(export);
    out += &format!(
        "def SkelRoot \"{ROOT_PRIM}\"\n{{\n    \
         matrix4d xformOp:transform = {}\n    uniform token[] xformOpOrder = [\"xformOp:transform\"]\n\n",
        matrix(&export.placement)
    );
    out += &skeleton_prim(&skeleton);
    out += &body_prim(export);
    for e in export.marked_effectors() {
        out += &marker_prim(export, e);
    }
    out.push_str("}\n");
    out
}

/// The layer's metadata: provenance, units, axes and the time codes of the postures.
fn layer_header(export: &HumanExport) -> String {
    let provenance = escape(&export.provenance.to_string());
    format!(
        "#usda 1.0\n(\n    customLayerData = {{\n        string generator = \"reachpose {}\"\n        \
         string model = \"{}\"\n        string provenance = \"{provenance}\"\n    }}\n    \
         defaultPrim = \"{ROOT_PRIM}\"\n    metersPerUnit = 1\n    upAxis = \"Y\"\n    \
         startTimeCode = 0\n    endTimeCode = {}\n    timeCodesPerSecond = {FPS}\n    \
         framesPerSecond = {FPS}\n)\n\n",
        env!("CARGO_PKG_VERSION"),
        escape(export.model.name()),
        export.postures.len() - 1
    )
}

/// The Skeleton prim, with its SkelAnimation inside, closing the SkelRoot's children
/// block it opens: bind transforms in skeleton space (frame 0), rest transforms local.
fn skeleton_prim(skeleton: &Skeleton) -> String {
    // Joint paths: each joint's name under its parent's path.
    let mut paths: Vec<String> = Vec::with_capacity(skeleton.joints.len());
    for joint in &skeleton.joints {
        let path = match joint.parent {
            Some(p) => format!("{}/{}", paths[p], joint.name),
            None => joint.name.clone(),
        };
        paths.push(path);
    }
    let joints = token_array(&paths);
    let bind = matrix_array(&skeleton.bind);
    let rest: Vec<IsometryMatrix3<f64>> = skeleton
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| match joint.parent {
            Some(p) => skeleton.bind[p].inverse() * skeleton.bind[j],
            None => skeleton.bind[j],
        })
        .collect();
    format!(
        "    def Skeleton \"Skeleton\" (\n        prepend apiSchemas = [\"SkelBindingAPI\"]\n    )\n    {{\n        \
         uniform token[] joints = {joints}\n        uniform matrix4d[] bindTransforms = {bind}\n        \
         uniform matrix4d[] restTransforms = {}\n        rel skel:animationSource = </{ROOT_PRIM}/Skeleton/Postures>\n\n{}",
        matrix_array(&rest),
        animation_prim(skeleton, &joints),
    )
}

/// The SkelAnimation: local transforms, posture k at time k.
fn animation_prim(skeleton: &Skeleton, joints: &str) -> String {
    // Row k at time k, each row an array of `cell`s.
    let rows = |cell: &dyn Fn(&IsometryMatrix3<f64>) -> String| -> Vec<String> {
        skeleton
            .local
            .iter()
            .map(|local| {
                let cells: Vec<String> = local.iter().map(cell).collect();
                format!("[{}]", cells.join(", "))
            })
            .collect()
    };
    let translations = rows(&|m| tuple(m.translation.vector.as_slice()));
    let rotations: Vec<String> = skeleton
        .local_rotations()
        .iter()
        .map(|row| {
            // USD writes quaternions real part first.
            let cells: Vec<String> = row.iter().map(|q| tuple(&[q.w, q.i, q.j, q.k])).collect();
            format!("[{}]", cells.join(", "))
        })
        .collect();
    let scales = vec!["(1, 1, 1)"; skeleton.joints.len()].join(", ");
    format!(
        "        def SkelAnimation \"Postures\"\n        {{\n            uniform token[] joints = {joints}\n{}{}            \
         half3[] scales = [{scales}]\n        }}\n    }}\n\n",
        held("float3[] translations", &translations, "            "),
        held("quatf[] rotations", &rotations, "            "),
    )
}

/// The body mesh, bound rigidly (one influence per vertex).
fn body_prim(export: &HumanExport) -> String {
    let body = body_mesh(export.model, export.body_posture);
    let points: Vec<String> = body.positions.iter().map(|p| tuple(p)).collect();
    let normals: Vec<String> = body.normals.iter().map(|n| tuple(n)).collect();
    let indices: Vec<String> = body
        .triangles
        .iter()
        .flatten()
        .map(|i| i.to_string())
        .collect();
    let joint_indices: Vec<String> = body
        .vertex_frames
        .iter()
        .map(|f| Skeleton::vertex_joint(*f).to_string())
        .collect();
    // The bind pose's bounds: without an authored extent a viewer computes none (or
    // frames the wrong box).
    let mut lower = [f64::INFINITY; 3];
    let mut upper = [f64::NEG_INFINITY; 3];
    for p in &body.positions {
        for c in 0..3 {
            lower[c] = lower[c].min(p[c]);
            upper[c] = upper[c].max(p[c]);
        }
    }
    format!(
        "    def Mesh \"Body\" (\n        prepend apiSchemas = [\"SkelBindingAPI\"]\n    )\n    {{\n        \
         uniform token subdivisionScheme = \"none\"\n        float3[] extent = [{}, {}]\n        \
         point3f[] points = [{}]\n        \
         normal3f[] normals = [{}] (\n            interpolation = \"vertex\"\n        )\n        \
         int[] faceVertexCounts = [{}]\n        int[] faceVertexIndices = [{}]\n        \
         color3f[] primvars:displayColor = [{}]\n        \
         int[] primvars:skel:jointIndices = [{}] (\n            elementSize = 1\n            interpolation = \"vertex\"\n        )\n        \
         float[] primvars:skel:jointWeights = [{}] (\n            elementSize = 1\n            interpolation = \"vertex\"\n        )\n        \
         matrix4d primvars:skel:geomBindTransform = {}\n        rel skel:skeleton = </{ROOT_PRIM}/Skeleton>\n    }}\n\n",
        tuple(&lower),
        tuple(&upper),
        points.join(", "),
        normals.join(", "),
        vec!["3"; body.triangles.len()].join(", "),
        indices.join(", "),
        tuple(&crate::SKIN_COLOR),
        joint_indices.join(", "),
        vec!["1"; body.positions.len()].join(", "),
        matrix(&IsometryMatrix3::identity()),
    )
}

/// The marker sphere of effector `e`, its position a time sample per posture, invisible
/// in the postures that leave that hand free.
fn marker_prim(export: &HumanExport, e: usize) -> String {
    let count = export.postures.len();
    let positions: Vec<String> = export
        .marker_positions(e)
        .iter()
        .map(|position| tuple(position))
        .collect();
    let visibility = if (0..count).all(|k| export.is_marked(k, e)) {
        String::new()
    } else {
        let shown: Vec<String> = (0..count)
            .map(|k| {
                let token = if export.is_marked(k, e) {
                    "inherited"
                } else {
                    "invisible"
                };
                format!("\"{token}\"")
            })
            .collect();
        held("token visibility", &shown, "        ")
    };
    format!(
        "    def Sphere \"{}\"\n    {{\n        double radius = {}\n        \
         float3[] extent = [{}, {}]\n        \
         color3f[] primvars:displayColor = [{}]\n{}{}        \
         uniform token[] xformOpOrder = [\"xformOp:translate\"]\n    }}\n\n",
        crate::marker_name(&export.model.effectors()[e].name),
        crate::MARKER_RADIUS,
        // The schema's fallback extent is that of its fallback radius, 1 m.
        tuple(&[-crate::MARKER_RADIUS; 3]),
        tuple(&[crate::MARKER_RADIUS; 3]),
        tuple(&crate::MARKER_COLOR),
        held("double3 xformOp:translate", &positions, "        "),
        visibility,
    )
}

/// The lines of attribute `declaration` (type and name) holding `values[k]` at time k,
/// each line indented by `indent`. The first value is also the attribute's default, so a
/// viewer that plays no animation (or reads the default time) shows the first row. A
/// single posture is a time sample too: Blender's USD importer reads only time samples
/// (from the default alone it imported the bind pose).
fn held(declaration: &str, values: &[String], indent: &str) -> String {
    let mut lines = format!("{indent}{declaration} = {}\n", values[0]);
    lines += &format!("{indent}{declaration}.timeSamples = {{\n");
    for (k, value) in values.iter().enumerate() {
        lines += &format!("{indent}    {k}: {value},\n");
    }
    lines += &format!("{indent}}}\n");
    lines
}

/// `values` as a USD tuple literal: `(a, b, c)`.
fn tuple(values: &[impl std::fmt::Display]) -> String {
    let items: Vec<String> = values.iter().map(ToString::to_string).collect();
    format!("({})", items.join(", "))
}

/// A rigid transform as a USD matrix4d literal (row-vector convention: transposed).
fn matrix(t: &IsometryMatrix3<f64>) -> String {
    let m = t.to_homogeneous();
    let rows: Vec<String> = (0..4)
        .map(|r| tuple(m.column(r).as_slice())) // USD row r is our column r
        .collect();
    format!("( {} )", rows.join(", "))
}

fn matrix_array(ts: &[IsometryMatrix3<f64>]) -> String {
    let items: Vec<String> = ts.iter().map(matrix).collect();
    format!("[{}]", items.join(", "))
}

fn token_array(tokens: &[String]) -> String {
    let items: Vec<String> = tokens.iter().map(|t| format!("\"{t}\"")).collect();
    format!("[{}]", items.join(", "))
}

/// `text` as the inside of a .usda string literal: quotes, backslashes and line breaks
/// escaped (a raw carriage return, like a raw newline, ends the literal for pxr), other
/// control characters as `\xHH`.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c.is_ascii_control() => out.push_str(&format!("\\x{:02x}", c as u32)),
            c => out.push(c),
        }
    }
    out
}
