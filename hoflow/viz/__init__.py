"""Viewer page, offscreen video and mesh export for hoflow motion files.

>>> from hoflow.viz import write_viewer, render_video, export_glb, export_obj_sequence
>>> write_viewer(["a.npz", "b.npz"], "page.html")      # self-contained three.js page
>>> sequence_to_html(seq, "seq.html"); sequence_render(seq, "seq.mp4")   # one Sequence

A :class:`hoflow.data.Sequence` is data plus its file I/O; viewing it is done here.
"""

from __future__ import annotations

__all__ = ["write_viewer", "render_video", "export_glb", "export_obj_sequence", "build_scene",
           "Scene", "sequence_to_html", "sequence_render"]


def __getattr__(name: str):
    # Lazy: `import hoflow.viz` stays cheap; each output pulls its own dependencies.
    if name in ("write_viewer", "viewer_html"):
        from hoflow.viz import html
        return getattr(html, name)
    if name in ("build_scene", "Scene", "load_sequences", "HandTrack"):
        from hoflow.viz import scene
        return getattr(scene, name)
    if name in ("render_video", "render_frames"):
        from hoflow.viz import video
        return getattr(video, name)
    if name in ("export_glb", "export_obj_sequence"):
        from hoflow.viz import export
        return getattr(export, name)
    raise AttributeError(name)


def sequence_to_html(seq, path, force: bool = False, **kwargs):
    """Write the self-contained viewer page of one Sequence to ``path`` (see write_viewer)."""
    from hoflow.viz.html import write_viewer
    return write_viewer([seq], path, force=force, **kwargs)


def sequence_render(seq, path, force: bool = False, **kwargs):
    """Render one Sequence offscreen to an .mp4 / .gif at ``path`` (see render_video)."""
    from hoflow.viz.video import render_video
    return render_video(seq, path, force=force, **kwargs)
