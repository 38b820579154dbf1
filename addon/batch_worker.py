"""One bpy process of the batch command (started by batch.py as ``--worker``).

It enables the extension from this folder, loads the scene once, adds the human if the
scene has none, then takes tasks one by one from stdin (JSON lines; ``null`` ends it)
and answers each over the result pipe after its files are in place. Every posture is
the extension's own: ``reachpose.solve(warm_start=False)`` on the rig's target empties,
``reachpose.export_gltf`` / ``export_usd`` for the files.
"""

from __future__ import annotations

import collections
import importlib.util
import json
import os
import runpy
import sys
import time
import traceback
from pathlib import Path

import batch_tasks as bt

HERE = Path(__file__).resolve().parent
ADDON_MODULE = "reachpose_batch_addon"
"""The name the add-on is imported under here (not ``reachpose``: that is the engine)."""
SPHERE_RADIUS = 0.035
SPHERE_COLOURS = {
    "right_hand": (0.85, 0.08, 0.08, 1.0),
    "left_hand": (0.08, 0.25, 0.9, 1.0),
}
SKIN = (0.82, 0.62, 0.5, 1.0)

# Default cameras in the human's model frame (x left, y up, z forward; metres from frame 0).
# Seated: from above the passenger side and ahead of the driver, just below a car's roof,
# looking down across the wheel: both hands stay in sight at the wheel, the gear lever, the
# centre stack and the door handle (from the passenger seat at shoulder height, as
# scenes/vehicle_interior/render.py's "side" view, the centre stack hid the hand tuning
# the radio and the torso the hand at the door). Standing: a three-quarter view from the
# front right that holds the whole figure and raised hands.
CAMERAS = {
    "seated": {"eye": (-0.75, 0.85, 0.45), "look": (0.05, 0.3, 0.25), "lens": 18.0},
    "standing": {"eye": (-2.0, 0.25, 2.0), "look": (-0.05, -0.12, 0.15), "lens": 35.0},
}


def seat_placement(matrix):
    """The seat's world position and orientation with its scale taken out (as the
    engine's pose-scene places a human): the human keeps its own size, whatever the
    seat node's scale. A sheared, degenerate or mirrored seat is refused (ValueError);
    one orthogonal to 1e-4 gives its nearest rotation."""
    import numpy as np
    from mathutils import Matrix

    m = np.array(matrix, dtype=np.float64)
    r = m[:3, :3].copy()
    lengths = np.linalg.norm(r, axis=0)
    if not np.all(np.isfinite(lengths)) or lengths.min() <= 1e-12:
        raise ValueError("the 'seat' object's transform is degenerate (a zero scale)")
    r /= lengths
    if np.abs(r.T @ r - np.eye(3)).max() >= 1e-4 or np.linalg.det(r) <= 0.0:
        raise ValueError(
            "the 'seat' object is sheared or mirrored; a seat must be placed by a "
            "rotation and a translation (and any scale)"
        )
    # The nearest rotation (U V^T of the SVD), as pose-scene takes it: a seat orthogonal
    # only to 1e-4 (a file's single-precision matrix) would shear the human a little.
    u, _, vt = np.linalg.svd(r)
    placed = np.eye(4)
    placed[:3, :3], placed[:3, 3] = u @ vt, m[:3, 3]
    return Matrix(placed.tolist())


class TaskError(Exception):
    """This task cannot run (the message says why); the batch goes on."""


def load_addon():
    """The extension package from this folder, registered in a fresh Blender."""
    if ADDON_MODULE in sys.modules:
        return sys.modules[ADDON_MODULE]
    spec = importlib.util.spec_from_file_location(
        ADDON_MODULE, HERE / "__init__.py", submodule_search_locations=[str(HERE)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[ADDON_MODULE] = module
    spec.loader.exec_module(module)
    return module


class Session:
    def __init__(self, config: dict):
        import bpy

        self.bpy, self.config = bpy, config
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.addon = load_addon()
        self.addon.register()
        self.rigmod = importlib.import_module(f"{ADDON_MODULE}.rig")
        self.frames = importlib.import_module(f"{ADDON_MODULE}.frames")
        self.properties = importlib.import_module(f"{ADDON_MODULE}.properties")
        self.solving = importlib.import_module(f"{ADDON_MODULE}.solving")
        self._load_scene(config["scene"])
        # Blender units to the metre in the loaded scene (its Unit Scale): the spheres,
        # the camera's clipping and fit are sized by it, as add_human sizes the human.
        self.per_metre = self.rigmod.units_per_metre()
        self.scene = bpy.context.scene
        # Target names are looked up among the scene file's own objects only, never the
        # batch's (its rig and target empties, spheres, camera), which move per task.
        own = {o.name: o for o in bpy.data.objects}
        self.rig, self.posture = self._find_or_add_human()
        # The posture the scene was saved with: every task's solve starts from it (see _solve).
        saved = self.rig.get(self.properties.Q_PROPERTY)
        self.saved_q = None if saved is None else [float(v) for v in saved]
        batch_made = {self.rig.name, *(c.name for c in self.rig.children)}
        for hand in SPHERE_COLOURS:
            empty = self.rigmod.target_object(self.rig, hand)
            if empty is not None:
                batch_made.add(empty.name)
        self.scene_objects = {n: o for n, o in own.items() if n not in batch_made}
        # A glTF scene's targets are its nodes, named as the file names them.
        scene = config["scene"]
        self.gltf_names = (
            collections.Counter(bt.gltf_node_names(Path(scene)))
            if scene and Path(scene).suffix.lower() in (".glb", ".gltf")
            else None
        )
        self.model_name = self._model_name(self.rig)
        self._body_material()
        self._camera(config["camera"])
        self._render_settings()
        self.spheres = {hand: self._sphere(hand) for hand in SPHERE_COLOURS}
        bpy.context.view_layer.update()

    # --- setup ---------------------------------------------------------------------------

    def _load_scene(self, scene: str | None) -> None:
        bpy = self.bpy
        if scene is None:
            return
        suffix = Path(scene).suffix.lower()
        if suffix == ".blend":
            bpy.ops.wm.open_mainfile(filepath=scene, load_ui=False)
        elif suffix in (".glb", ".gltf"):
            if humans := bt.human_roots(Path(scene)):
                # It imports as a plain armature and mesh, which the batch cannot pose.
                raise ValueError(
                    f"the scene already holds a human reachpose wrote (node {humans[0]!r}); "
                    f"the batch would add a second: give it the scene the human was posed into"
                )
            bpy.ops.import_scene.gltf(filepath=scene)
        elif suffix == ".py":
            runpy.run_path(scene, run_name="__reachpose_scene__")
        else:
            raise ValueError(f"unknown scene type {suffix}")

    def _model_name(self, rig) -> str:
        """The rig's model as Add Human named it (m50, ...), else the stored model's name."""
        return rig.reachpose.model_name or self.rigmod.compiled(rig).model.name

    def _find_or_add_human(self):
        bpy, rigmod = self.bpy, self.rigmod
        view_layer = bpy.context.view_layer
        rigs = sorted(
            (o for o in view_layer.objects if rigmod.is_rig(o)), key=lambda o: o.name
        )
        # The rendered scene's own seat (another scene of a .blend may have one too).
        seat = bpy.context.scene.objects.get("seat")
        posture = "seated" if seat is not None else "standing"
        if rigs:
            # The scene's own human is posed as it is, with its own model.
            rig = rigs[0]
            settings = rig.reachpose
            if settings.retarget_rig is not None:
                # Its solve would pose that armature and leave the human's own posture
                # (what the batch records, renders and exports) as it was.
                raise ValueError(
                    f"the scene's reachpose human {rig.name!r} poses another rig "
                    f"({settings.retarget_rig.name!r}, its 'Pose another rig' setting), which "
                    f"the batch does not record, render or export: clear that setting and save "
                    f"the scene again"
                )
            if settings.live:
                # Live mode would warm-solve each task as its targets move, before the batch's
                # own cold solve: off for the session (the scene file is not saved).
                settings.live = False
            have = self._model_name(rig)
            wanted = self.config["model"]
            if wanted is not None and wanted != have:
                raise ValueError(
                    f"--model {wanted}: the scene has its own reachpose human {rig.name!r} "
                    f"of model {have!r}, which the batch poses; leave out --model (or pass "
                    f"--model {have})"
                )
            return rig, posture
        if (
            view_layer.objects.active is not None
            and view_layer.objects.active.mode != "OBJECT"
        ):
            bpy.ops.object.mode_set(mode="OBJECT")
        result = bpy.ops.reachpose.add_human(
            model=self.config["model"] or "m50", posture=posture
        )
        if result != {"FINISHED"}:
            raise RuntimeError(f"reachpose.add_human: {result}")
        rig = view_layer.objects.active
        if seat is not None:
            # The rig's origin is the model's frame 0, which the seat node marks.
            view_layer.update()
            # Placed by the seat, sized by the scene's units (add_human's scale).
            from mathutils import Matrix

            rig.matrix_world = seat_placement(seat.matrix_world) @ Matrix.Scale(rig.scale.x, 4)
        view_layer.update()
        return rig, posture

    def _material(self, name: str, colour) -> object:
        bpy = self.bpy
        mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
        mat.diffuse_color = colour
        if getattr(mat, "use_nodes", False) and mat.node_tree is not None:
            bsdf = mat.node_tree.nodes.get("Principled BSDF")
            if bsdf is not None:
                bsdf.inputs["Base Color"].default_value = colour
        return mat

    def _body_material(self) -> None:
        for child in self.rig.children:
            if child.type == "MESH" and not child.data.materials:
                child.data.materials.append(self._material("reachpose_skin", SKIN))

    def _sphere(self, hand: str):
        import bmesh

        bpy = self.bpy
        mesh = bpy.data.meshes.new(f"reachpose_batch.target.{hand}")
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(
            bm, u_segments=16, v_segments=8, radius=SPHERE_RADIUS * self.per_metre
        )
        bm.to_mesh(mesh)
        bm.free()
        mesh.shade_smooth()
        mesh.materials.append(
            self._material(f"reachpose_batch.{hand}", SPHERE_COLOURS[hand])
        )
        obj = bpy.data.objects.new(f"reachpose_batch.target.{hand}", mesh)
        self.scene.collection.objects.link(obj)
        obj.hide_render = True
        return obj

    def _camera(self, name: str | None) -> None:
        bpy, scene = self.bpy, self.scene
        self.fit_camera = None
        if name:
            # The rendered scene's own (another scene of a .blend may have one of that name).
            obj = scene.objects.get(name)
            if obj is None or obj.type != "CAMERA":
                cameras = sorted(o.name for o in scene.objects if o.type == "CAMERA")
                raise ValueError(
                    f"--camera {name!r}: no camera object of that name in scene "
                    f"{scene.name!r} (its cameras: {cameras or 'none'})"
                )
            scene.camera = obj
            return
        if scene.camera is not None:
            return
        from mathutils import Vector

        view = CAMERAS[self.posture]
        m = self.rigmod.model_frame_matrix(self.rig)
        eye = Vector(self.frames.model_point_to_world(m, view["eye"]))
        look = Vector(self.frames.model_point_to_world(m, view["look"]))
        data = bpy.data.cameras.new("reachpose_batch.camera")
        data.lens = view["lens"]
        # Blender's camera defaults (0.1 to 1000 units), in metres.
        data.clip_start, data.clip_end = 0.1 * self.per_metre, 1000.0 * self.per_metre
        self.base_clip_end = data.clip_end
        camera = bpy.data.objects.new("reachpose_batch.camera", data)
        scene.collection.objects.link(camera)
        camera.location = eye
        camera.rotation_euler = (look - eye).to_track_quat("-Z", "Y").to_euler()
        scene.camera = camera
        # The standing view is refitted to each task's posed body and target spheres
        # (raised hands stay in frame); the seated one keeps its place in the cabin.
        self.fit_camera = camera if self.posture == "standing" else None

    def _fit_camera(self) -> None:
        """Moves the batch's own standing camera along its view axis (same direction) so
        the posed body and the shown target spheres all fit in the frame."""
        import numpy as np

        camera = self.fit_camera
        if camera is None:
            return
        bpy = self.bpy
        depsgraph = bpy.context.evaluated_depsgraph_get()
        points = []
        for child in self.rig.children:
            if child.type != "MESH":
                continue
            evaluated = child.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            try:
                co = np.empty(len(mesh.vertices) * 3)
                mesh.vertices.foreach_get("co", co)
                m = np.array(evaluated.matrix_world)
                points.append(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
            finally:
                evaluated.to_mesh_clear()
        corners = SPHERE_RADIUS * self.per_metre * np.array(
            [[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=float
        )
        for sphere in self.spheres.values():
            if not sphere.hide_render:
                points.append(np.array(sphere.location) + corners)
        if not points:
            return
        w, h = self.config["size"]
        location, distance = bt.camera_fit(
            np.concatenate(points), camera.matrix_world, camera.data.sensor_width, camera.data.lens, w, h,
            nearest=0.5 * self.per_metre,
        )
        from mathutils import Vector

        camera.location = Vector(location)
        # From this task alone (not grown by the tasks this worker ran before it).
        camera.data.clip_end = max(self.base_clip_end, distance * 4)
        self.bpy.context.view_layer.update()

    def _render_settings(self) -> None:
        bpy, scene = self.bpy, self.scene
        engine = bt.RENDER_ENGINES[self.config["render"]]
        scene.render.engine = engine
        if scene.world is None:
            scene.world = bpy.data.worlds.new("reachpose_batch.world")
            scene.world.color = (0.6, 0.62, 0.66)
        if engine == "BLENDER_WORKBENCH":
            shading = scene.display.shading
            shading.light = "STUDIO"
            shading.color_type = "MATERIAL"
            shading.show_shadows = True
        else:
            scene.cycles.samples = 32
            scene.cycles.device = "CPU"
            if not any(o.type == "LIGHT" for o in scene.objects):
                sun = bpy.data.objects.new(
                    "reachpose_batch.sun",
                    bpy.data.lights.new("reachpose_batch.sun", "SUN"),
                )
                sun.data.energy = 3.0
                sun.rotation_euler = (0.7, 0.2, -0.6)
                scene.collection.objects.link(sun)
            world = scene.world
            world.use_nodes = True
            background = world.node_tree.nodes.get("Background")
            if background is not None:
                background.inputs["Color"].default_value = (0.6, 0.62, 0.66, 1.0)
                background.inputs["Strength"].default_value = 1.0
        scene.render.resolution_x, scene.render.resolution_y = self.config["size"]
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.render.image_settings.file_format = "PNG"

    # --- one task ---------------------------------------------------------------------------

    def run(self, task: dict) -> dict:
        record = {
            "task": task["name"],
            "index": task["index"],
            "row": task["row"],
            "fingerprint": dict(self.config["fingerprint"], row=task["row"]),
            "model": self.model_name,
            "files": {},
        }
        try:
            if task["error"]:
                raise TaskError(task["error"])
            self._task(task, record)
        except TaskError as err:
            record.update(status=bt.FAILED, message=str(err))
        except Exception as err:  # noqa: BLE001 (anything else is this task's failure too, not the batch's)
            record.update(status=bt.FAILED, message=f"{type(err).__name__}: {err}")
            traceback.print_exc()
        return record

    def _task(self, task: dict, record: dict) -> None:
        world = self._target_positions(task)
        self._place_targets(world)
        self._solve(record)
        for hand, sphere in self.spheres.items():
            sphere.hide_render = hand not in world
            if hand in world:
                sphere.location = world[hand]
        self.bpy.context.view_layer.update()
        self._fit_camera()
        self._render(task["stem"], record)
        self._export(task["stem"], record)

    def _target_positions(self, task: dict) -> dict[str, tuple]:
        """Each hand's target in world space: the row's model-frame coordinates, or the
        position of the scene object it names."""
        rigmod = self.rigmod
        world = {}
        # The model frame as the rig's (possibly posed) root bone carries it, as solve reads it.
        matrix = rigmod.model_frame_matrix(self.rig)
        for hand, p in task["coords"].items():
            world[hand] = tuple(self.frames.model_point_to_world(matrix, p))
        for hand, name in task["objects"].items():
            if self.gltf_names is not None and (why := bt.ambiguous_node(name, self.gltf_names)):
                raise TaskError(f"{hand}: {why}")
            obj = self.scene_objects.get(name)
            if obj is None:
                raise TaskError(
                    f"{hand}: no object named {name!r} among the scene's own objects "
                    f"(the batch's human, its target empties, spheres and camera do not count)"
                )
            try:
                # Blender keeps no up-to-date world position of what it does not evaluate.
                rigmod.check_evaluated(obj, f"{hand}: target")
            except rigmod.RigError as err:
                raise TaskError(str(err)) from err
            world[hand] = tuple(obj.matrix_world.translation)
        return world

    def _place_targets(self, world: dict[str, tuple]) -> None:
        """Moves the rig's target empties there, sets its Hands to the hands given, drops
        the previous task's keys and makes the rig the one selected, active object."""
        bpy, rig = self.bpy, self.rig
        view_layer = bpy.context.view_layer
        for hand, location in world.items():
            empty = self.rigmod.target_object(rig, hand)
            if empty is None:
                raise TaskError(f"the rig has no target empty for {hand}")
            empty.matrix_world.translation = location
        rig.reachpose.hands = (
            "BOTH"
            if len(world) == 2
            else ("RIGHT" if "right_hand" in world else "LEFT")
        )
        # One key per task: the previous task's action goes.
        anim = rig.animation_data
        if anim is not None and anim.action is not None:
            action = anim.action
            anim.action = None
            bpy.data.actions.remove(action)
        for obj in view_layer.objects.selected:
            obj.select_set(False)
        rig.select_set(True)
        view_layer.objects.active = rig
        view_layer.update()
        from mathutils import Vector

        for hand, location in world.items():
            # A scene's own human may hold its empties with constraints or drivers: the
            # solve would reach where they hold them, not the task's target.
            empty = self.rigmod.target_object(rig, hand)
            held = empty.matrix_world.translation
            if (held - Vector(location)).length > 1e-6 * max(1.0, Vector(location).length):
                raise TaskError(
                    f"{hand}: the target empty {empty.name!r} stays at {tuple(round(v, 4) for v in held)} "
                    f"when the batch moves it to {tuple(round(v, 4) for v in location)} (its "
                    f"constraints or drivers hold it): free it, or name the target object "
                    f"in the task instead"
                )

    def _solve(self, record: dict) -> None:
        """A cold solve with the add-on's own operator; its answer into the record."""
        bpy, rig, rigmod = self.bpy, self.rig, self.rigmod
        # With locked joints even a cold solve starts from the rig's stored posture (the
        # locks hold its angles): the scene's own, not the one the previous task left, so
        # no answer depends on row order or on which worker took it.
        if self.saved_q is None:
            rig.pop(self.properties.Q_PROPERTY, None)
        else:
            rig[self.properties.Q_PROPERTY] = self.saved_q
        start = time.perf_counter()
        try:
            bpy.ops.reachpose.solve(warm_start=False)
        except RuntimeError as err:
            raise TaskError(f"reachpose.solve: {str(err).strip()}") from err
        record["solve_time_s"] = time.perf_counter() - start
        # The operator returns only {'FINISHED'}; solving.record() keeps the outcome on the
        # rig: the solver's message and whether the posed hands are off its answer.
        message = str(rig.get(self.solving.MESSAGE_PROPERTY, ""))
        off_target = bool(rig.get(self.solving.OFF_TARGET_PROPERTY, False))
        if off_target:
            # Posed off its targets (bone constraints move the hands after posing, an empty
            # moves with the rig): the render and exports do not show the solve's answer.
            message = f"posed off its targets: {message}"
        model = rigmod.compiled(rig).model
        targets = rigmod.read_targets(
            rig, model
        )  # what the solve saw, through the add-on's own path
        record.update(
            status=rig.reachpose.status,
            message=message,
            off_target=off_target,
            objective=float(rig[self.solving.OBJECTIVE_PROPERTY]),
            errors={k: float(v) for k, v in rig[self.solving.ERRORS_PROPERTY].items()},
            targets={k: [float(x) for x in v] for k, v in targets.items()},
            q=[float(v) for v in rig[self.properties.Q_PROPERTY]],
            dof_names=list(model.dof_names),
        )

    def _render(self, stem: str, record: dict) -> None:
        """The render, written under a temporary name and renamed to ``<stem>.png``."""
        out, tmp = Path(self.config["out"]), Path(self.config["tmp"])
        start = time.perf_counter()
        self.bpy.ops.render.render()
        tmp_png = tmp / f"{stem}.{os.getpid()}.png"
        self.bpy.data.images["Render Result"].save_render(str(tmp_png))
        os.replace(tmp_png, out / f"{stem}.png")
        record["render_time_s"] = time.perf_counter() - start
        record["files"]["png"] = f"{stem}.png"

    def _export(self, stem: str, record: dict) -> None:
        """The asked-for exports, with the add-on's own operators, each written under a
        temporary name and renamed."""
        out, tmp = Path(self.config["out"]), Path(self.config["tmp"])
        start = time.perf_counter()
        bpy = self.bpy
        view_layer = bpy.context.view_layer
        # A folder of this worker's own: the USD exporter writes textures beside its file
        # under fixed names, which two workers sharing one folder would both move.
        work = tmp / f"export.{os.getpid()}"
        work.mkdir(parents=True, exist_ok=True)
        for kind, op, suffix in (
            ("gltf", bpy.ops.reachpose.export_gltf, ".glb"),
            ("usd", bpy.ops.reachpose.export_usd, ".usdc"),
        ):
            if not self.config[kind]:
                continue
            view_layer.objects.active = self.rig
            tmp_file = work / f"{stem}{suffix}"
            try:
                op(filepath=str(tmp_file))
            except RuntimeError as err:
                raise TaskError(f"reachpose.export_{kind}: {str(err).strip()}") from err
            os.replace(tmp_file, out / f"{stem}{suffix}")
            record["files"][kind] = f"{stem}{suffix}"
            _move_textures(work, out)
        if self.config["gltf"] or self.config["usd"]:
            record["export_time_s"] = time.perf_counter() - start


def _move_textures(tmp: Path, out: Path) -> None:
    """The textures an export wrote beside its file (Blender's USD exporter writes the
    world's dome light as ``textures/color_<rgb>.exr``) moved beside the renamed file: the
    .usdc referred to a texture left in the temporary folder. One folder for every task's
    files: the same scene writes the same textures under the same names."""
    written = tmp / "textures"
    if not written.is_dir():
        return
    kept = out / "textures"
    kept.mkdir(exist_ok=True)
    for texture in written.iterdir():
        os.replace(texture, kept / texture.name)


def _where(err: Exception) -> str:
    """Where in a scene script `err` was raised ("scene.py line 12: "), if it was there;
    the worker's log, which has the whole traceback, does not outlive a failed setup."""
    for frame in reversed(traceback.extract_tb(err.__traceback__)):
        if frame.name == "<module>" and not frame.filename.startswith(str(Path(__file__).parent)):
            return f"{Path(frame.filename).name} line {frame.lineno}: "
    return ""


def main(config_path: Path, fd: int) -> int:
    pipe = os.fdopen(fd, "w", encoding="utf-8")

    def send(message: dict) -> None:
        pipe.write(json.dumps(message) + "\n")
        pipe.flush()

    config = json.loads(config_path.read_text(encoding="utf-8"))
    try:
        session = Session(config)
    except Exception as err:  # noqa: BLE001 (any setup failure is reported to the driver)
        traceback.print_exc()
        send({"event": "fatal", "message": f"scene setup failed: {_where(err)}{type(err).__name__}: {err}"})
        return 3
    send({"event": "ready"})
    out = Path(config["out"])
    for line in sys.stdin:
        task = json.loads(line)
        if task is None:
            break
        record = session.run(task)
        path = bt.record_file(out, task["stem"])
        try:
            bt.write_atomic(path, json.dumps(record))
        except OSError as err:
            traceback.print_exc()
            record.update(
                status=bt.FAILED,
                message=f"its record could not be saved: {err.strerror}",
            )
        send({"event": "result", "record": record})
    return 0
