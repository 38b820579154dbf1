"""Makes variant.json, a test model that differs from the built-ins in every way a valid
model may: other names, 29 DOFs, three end-effectors (one off its frame's origin), a
frame without a joint carrying a fixed rotation (absolute clavicle angles), fixed
transforms inside a chain, and a non-zero neutral posture.

Run from this folder: python3 make_variant.py (reads ../../models/f05.json).
"""
import json
import math

base = json.load(open("../../models/f05.json"))
rename = lambda name: name.replace("right_", "r_").replace("left_", "l_").replace("spine_", "lumbar_thoracic_")

# Drop the left wrist deviation: 29 DOFs; its frame stays, jointless.
dropped = next(i for i, d in enumerate(base["dofs"]) if d["name"] == "left_wrist_deviation")
dofs = [d for i, d in enumerate(base["dofs"]) if i != dropped]
for d in dofs:
    d["name"] = rename(d["name"])
    if d["name"].endswith("elbow_flexion"):
        d["neutral"] = 0.2  # a slightly bent elbow at rest
    if d["name"] == "lumbar_thoracic_2_flexion":
        d["neutral"] = 0.05

frames = []
for f in base["frames"]:
    f = dict(f)
    f["name"] = rename(f["name"])
    if f["parent"] is not None:
        f["parent"] = rename(f["parent"])
    if f["dof"] is not None:
        if f["dof"] == dropped:
            f["dof"] = None
        elif f["dof"] > dropped:
            f["dof"] -= 1
    frames.append(f)

# Absolute clavicle angle: a jointless frame between the spine top and the right
# clavicle, turning 20 degrees about the vertical, which the clavicle frame's own fixed
# transform then undoes in part (15 degrees back).
def rot_y(deg, t=(0.0, 0.0, 0.0)):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return [[c, 0.0, s, t[0]], [0.0, 1.0, 0.0, t[1]], [-s, 0.0, c, t[2]], [0.0, 0.0, 0.0, 1.0]]

def matmul(a, b):
    return [[sum(a[r][k] * b[k][c] for k in range(4)) for c in range(4)] for r in range(4)]

clavicle = next(i for i, f in enumerate(frames) if f["name"] == "r_clavicle_protraction")
spine_top = frames[clavicle]["parent"]
frames.insert(clavicle, {"name": "r_clavicle_base", "parent": spine_top,
                         "fixed": rot_y(20.0, (0.0, -0.01, 0.0)),
                         "theta": 0.0, "d": 0.0, "a": 0.0, "alpha": 0.0, "dof": None})
frames[clavicle + 1]["parent"] = "r_clavicle_base"
frames[clavicle + 1]["fixed"] = matmul(rot_y(-15.0), frames[clavicle + 1]["fixed"])

end_effectors = [
    {"name": "r_grip", "frame": "r_palm", "point": [0.0, 0.0, 0.0]},
    {"name": "l_grip", "frame": "l_palm", "point": [0.0, 0.0, 0.0]},
    # A fingertip 6 cm beyond the palm centre along the hand.
    {"name": "r_fingertip", "frame": "r_palm", "point": [0.0, 0.0, 0.06]},
]

model = {
    "format": "reachpose-model/1",
    "name": "test_variant_f05",
    "description": "Test model derived from f05 by tests/data/make_variant.py.",
    "dofs": dofs,
    "frames": frames,
    "end_effectors": end_effectors,
}
json.dump(model, open("variant.json", "w"), indent=2)
print(f"variant.json: {len(dofs)} dofs, {len(frames)} frames, {len(end_effectors)} effectors")
