"""Live Preview: the wolf posed from its synthesised motion on frame changes, no action."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import ui_harness as h  # noqa: E402
from addon_helpers import add_wolf, heads_over, scene_state  # noqa: E402
from blender_addon import action_writer, bake, panels  # noqa: E402
from blender_addon.scene import control_points  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon", "shipped_model")


@pytest.fixture
def shipped_model():
    """The bundled model instead of the suite's stand-in: the preview must follow the path."""
    from blender_addon.core.model_files import BUNDLED_MODEL
    from blender_addon.preferences import preferences
    preferences(bpy.context).model_path = str(BUNDLED_MODEL)

MM = 1e-3
FRAMES = (1, 15, 40, 60, 73)


def user_walk(wolf):
    action = bpy.data.actions.new("MyWalk")
    wolf.animation_data_create().action = action
    wolf.pose.bones["Tail"].rotation_mode = "XYZ"
    wolf.pose.bones["Tail"].rotation_euler = (0.3, 0.0, 0.0)
    wolf.pose.bones["Tail"].keyframe_insert("rotation_euler", frame=1)
    return action


def test_live_preview_poses_the_wolf_on_frame_changes_with_no_action_and_equals_the_bake():
    wolf = add_wolf()
    own = user_walk(wolf)
    wolf.mann.live_preview = True
    assert wolf.animation_data.action is None and wolf.mann.preview_action == own
    assert wolf.mann.preview_error == ""
    previewed = heads_over(wolf, FRAMES)
    assert np.ptp(previewed[:, 0, :2], axis=0).max() > 1.0, "the wolf moves"
    assert len(bpy.data.actions) == 1, "no keys were written"

    wolf.mann.live_preview = False
    assert wolf.animation_data.action == own, "its action plays again"
    assert wolf.pose.bones["Tail"].rotation_mode == "XYZ"
    assert bpy.ops.mann.bake() == {"FINISHED"}
    np.testing.assert_allclose(heads_over(wolf, FRAMES), previewed, atol=MM)


def test_turning_the_preview_off_gives_the_wolf_back_as_it_was():
    wolf = add_wolf()
    own = user_walk(wolf)
    bpy.context.scene.frame_set(1)
    before = scene_state()
    wolf.mann.live_preview = True
    bpy.context.scene.frame_set(30)
    wolf.mann.live_preview = False
    bpy.context.scene.frame_set(1)
    assert scene_state() == before
    assert wolf.animation_data.action == own and wolf.mann.preview_action is None


def test_an_edit_refreshes_the_preview_at_the_next_frame_change():
    wolf = add_wolf()
    wolf.mann.live_preview = True
    first = heads_over(wolf, FRAMES)
    control_points(wolf)[-1].location.x += 2.0
    bpy.context.view_layer.update()
    edited = heads_over(wolf, FRAMES)
    assert np.abs(edited[-1] - first[-1]).max() > 0.5, "the preview follows the moved point"
    wolf.mann.live_preview = False
    assert bpy.ops.mann.bake() == {"FINISHED"}
    np.testing.assert_allclose(heads_over(wolf, FRAMES), edited, atol=MM)


@pytest.mark.parametrize("edit", ["styles", "hold", "control", "reorder", "remove"])
def test_other_edits_refresh_the_preview_too(edit):
    wolf = add_wolf()
    wolf.mann.live_preview = True
    first = heads_over(wolf, FRAMES)
    points = control_points(wolf)
    if edit == "styles":
        points[2].mann_point.styles = [0.0, 0.0, 0.0, 1.0] + [0.0] * 5  # sit
    elif edit == "hold":
        points[1].mann_point.motion_time = 2.0
    elif edit == "control":
        wolf.mann.control = 0.1
    else:
        bpy.context.view_layer.objects.active = wolf
        wolf.mann.active_point = 1
        if edit == "reorder":
            assert bpy.ops.mann.point_action(action="DOWN") == {"FINISHED"}
        else:
            assert bpy.ops.mann.point_action(action="REMOVE") == {"FINISHED"}
    bpy.context.view_layer.update()
    assert np.abs(heads_over(wolf, FRAMES) - first).max() > 0.01


def test_bake_writes_the_previewed_motion_without_a_second_synthesis(monkeypatch):
    wolf = add_wolf()
    wolf.mann.live_preview = True
    previewed = heads_over(wolf, FRAMES)
    monkeypatch.setattr(bake, "synthesize_steps", lambda *a, **k: pytest.fail("synthesised a second time"))
    assert bpy.ops.mann.bake() == {"FINISHED"}
    assert not wolf.mann.live_preview and wolf.animation_data.action == wolf.mann.baked_action
    np.testing.assert_allclose(heads_over(wolf, FRAMES), previewed, atol=MM)


def test_a_path_that_cannot_be_synthesised_shows_its_sentence_in_the_panel():
    wolf = add_wolf(points=[(0.0, 0.0, 0.0)])
    wolf.mann.live_preview = True
    assert wolf.mann.preview_error == "'Wolf' needs at least 2 control points to bake; it has 1."
    assert wolf.mann.preview_error in h.draw_panel(panels.MANN_PT_wolf).labels()
    bpy.context.view_layer.objects.active = wolf
    assert bpy.ops.mann.add_control_point(location=(0.0, -3.0, 0.0)) == {"FINISHED"}
    bpy.context.view_layer.update()
    assert wolf.mann.preview_error == ""
    assert np.ptp(heads_over(wolf, FRAMES)[:, 0, 1]) > 0.5


def test_a_cyclic_preview_loops_past_its_end():
    wolf = add_wolf()
    wolf.mann.cyclic = True
    wolf.mann.live_preview = True
    from blender_addon import preview as live
    shown = live.current_preview(bpy.context, wolf)
    n = shown.job.characters[0].loop.period
    np.testing.assert_allclose(heads_over(wolf, (n + 5,)), heads_over(wolf, (5,)), atol=1e-6)


def test_the_overlay_draws_the_synthesised_hips_path_beside_the_authored_one():
    from blender_addon import overlay
    wolf = add_wolf()
    assert overlay.path_drawing(wolf)["synthesised"] is None
    wolf.mann.live_preview = True
    drawing = overlay.path_drawing(wolf)
    hips = drawing["synthesised"]
    first, last = wolf.mann.frame_start, wolf.mann.frame_start + len(hips) - 1
    np.testing.assert_allclose(hips[[0, -1]], heads_over(wolf, (first, last))[:, 0], atol=MM)
    # where the wolf cuts the corner: its hips stay within reach of the authored path, not on it
    gaps = np.linalg.norm(hips[:, None, :2] - drawing["points"][None, :, :2], axis=-1).min(axis=1)
    assert gaps.max() < 0.5


def test_interactive_blender_synthesises_in_a_worker_thread_and_installs_on_the_main_thread():
    """(Background Blender refreshes synchronously; here the worker and the timer are called as
    interactive Blender calls them.)"""
    import threading
    from blender_addon import preview as live
    wolf = add_wolf()
    wolf.mann.live_preview = True
    shown = heads_over(wolf, FRAMES)
    control_points(wolf)[-1].location.x += 2.0
    job = bake.BakeJob(bpy.context, wolf)  # what refresh() makes on the main thread
    current = live.signature(wolf, bpy.context.scene)
    key = wolf.as_pointer()
    worker = threading.Thread(target=live._work, args=(key, job, current, wolf.mann.frame_start,
                                                       live.shown(wolf)))
    live._running[key] = worker
    worker.start()
    worker.join()
    assert live._collect() is None, "the timer stops when nothing is running"
    assert live.current_preview(bpy.context, wolf).job is job, "the worker's motion is on show"
    assert np.abs(heads_over(wolf, FRAMES)[-1] - shown[-1]).max() > 0.5


@pytest.mark.slow
def test_after_moving_the_last_point_of_a_75_s_path_the_refresh_takes_a_fifth_and_keeps_the_start():
    import time
    from blender_addon import preview as live
    scene = bpy.context.scene
    scene.render.fps = 30
    rng = np.random.default_rng(4)
    heading = np.cumsum(rng.normal(scale=0.5, size=76))
    steps = np.stack([np.cos(heading), np.sin(heading), np.zeros(76)], -1) * 1.6
    wolf = add_wolf(points=[tuple(p) for p in np.cumsum(steps, axis=0) - steps[0]])
    start = time.perf_counter()
    wolf.mann.live_preview = True
    first_seconds = time.perf_counter() - start
    first = live.shown(wolf)
    assert first.restart == 0 and first.job.characters[0].duration == pytest.approx(75.0)

    last = control_points(wolf)[-1]
    last.location.x += 1.0
    start = time.perf_counter()
    bpy.context.view_layer.update()  # background Blender: the refresh runs here
    refresh_seconds = time.perf_counter() - start
    second = live.shown(wolf)
    assert second is not first and second.restart > 0
    from blender_addon.core.postprocess import POST_LOOKAHEAD
    # The edit's reach: the rollout's restart less post-processing's look-ahead (60 Hz), at 30 fps.
    kept = int((second.restart - POST_LOOKAHEAD) / 2) - 1
    print(f"\n75 s path at 30 fps: first synthesis {first_seconds:.2f} s, refresh after moving the last point "
          f"{refresh_seconds:.2f} s ({refresh_seconds / first_seconds:.0%}), resumed from 60 Hz frame {second.restart}")
    # The refresh rolls out at most the path's last fifth again. Its time is printed above, not
    # asserted: on a shared machine a timed assert measures the neighbours.
    assert second.restart >= 0.8 * 75.0 * 60
    for name in ("rotations", "locations"):
        assert np.array_equal(getattr(second.keys, name)[:kept], getattr(first.keys, name)[:kept]), name
    character = second.job.characters[0]
    whole = action_writer.bone_keys(character.target, character.wolf_matrix, second.job.world_motion(),
                                    character.output.root_motion)
    # (each refresh measures the rig again: its float32 carries differ by ~1e-7 between measurements)
    np.testing.assert_allclose(second.keys.rotations, whole.rotations, atol=1e-6, err_msg="the spliced keys")
    end = heads_over(wolf, (wolf.mann.frame_start + len(second.keys.rotations) - 1,))[0, 0]
    assert np.linalg.norm(end[:2] - np.array(last.matrix_world.translation)[:2]) < 0.5, "it reaches the moved point"


@pytest.mark.parametrize("operator", ["bake", "bake_all", "clear_bake", "bake while stale"])
def test_bakes_switch_the_preview_off_first_so_the_take_plays(operator):
    wolf = add_wolf()
    own = user_walk(wolf)
    if operator == "clear_bake":
        assert bpy.ops.mann.bake() == {"FINISHED"}
    wolf.mann.live_preview = True
    if operator == "bake while stale":
        from blender_addon import preview as live
        live._previews.clear()  # as while a background synthesis runs
    assert getattr(bpy.ops.mann, operator.split()[0])() == {"FINISHED"}
    assert not wolf.mann.live_preview and wolf.mann.preview_action is None
    expected = own if operator == "clear_bake" else wolf.mann.baked_action
    assert wolf.animation_data.action == expected
    assert wolf.mann.user_action in (None, own)


def test_a_preview_survives_saving_and_reopening(tmp_path):
    from addon_helpers import enable_addon
    wolf = add_wolf()
    user_walk(wolf)
    wolf.mann.live_preview = True
    shown = heads_over(wolf, FRAMES)
    path = str(tmp_path / "preview.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon()
    from blender_addon.preferences import preferences
    from blender_addon.core.model_files import BUNDLED_MODEL
    preferences(bpy.context).model_path = str(BUNDLED_MODEL)
    bpy.ops.wm.open_mainfile(filepath=path)
    wolf = bpy.data.objects["Wolf"]
    assert wolf.animation_data.action is None and wolf.mann.preview_action.name == "MyWalk"
    np.testing.assert_allclose(heads_over(wolf, FRAMES), shown, atol=MM)
    wolf.mann.live_preview = False
    assert wolf.animation_data.action.name == "MyWalk", "its action plays again"
