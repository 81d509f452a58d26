"""The annotation tool: a local web page to mark memory dependency pairs on demonstrations.

``python -m memory.annotate DATASET`` serves one dataset folder (memory core format, :mod:`memory.data`) on
``http://127.0.0.1:PORT/``. The page shows one demonstration at a time as a filmstrip of its frames with the action
under each, a larger view of the frame under the cursor, the pairs as arcs and as a list, and a live preview of the
expert attention matrix E (:func:`memory.tokens.expert_matrix`). Clicking frame ``p`` and then frame ``q`` adds the
pair ``(p, q)`` (thesis appendix "Annotating Memory Dependency Pairs"). Every change is saved at once through the
annotation side file the dataset loader merges (:func:`memory.data.annotations.set_trajectory_pairs`), and the time
spent on each demonstration is recorded; ``python -m memory.annotate summary DATASET`` prints it as in the thesis'
annotation-time table. ``/play`` records new demonstrations from the keyboard, with their collection time.

Pieces: :mod:`memory.annotate.store` (the dataset, safe edits, times), :mod:`memory.annotate.frames` (images, E),
:mod:`memory.annotate.play` (play mode), :mod:`memory.annotate.app` (the FastAPI app), :mod:`memory.annotate.summary`.
"""

from memory.annotate.store import AnnotationStore, Conflict, NotFound, RequestError, pairs_version

__all__ = ["AnnotationStore", "Conflict", "NotFound", "RequestError", "create_app", "pairs_version"]


def create_app(*args, **kwargs):
    """:func:`memory.annotate.app.create_app`, imported lazily (FastAPI is the ``annotate`` extra)."""
    from memory.annotate.app import create_app as _create_app

    return _create_app(*args, **kwargs)
