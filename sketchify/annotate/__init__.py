"""``sketchify annotate``: the paper's sketching interface as a local web page.

One static page (``static/``: vanilla HTML, CSS and JavaScript, no build step, no CDN) served by
a stdlib ``ThreadingHTTPServer`` bound to 127.0.0.1. People draw goal sketches over (line mode)
or beside (free-hand mode) robot images; each save writes ``DIR/sketches/<name>_NN.png`` on white
at the image's size, copies the image to ``DIR/images/<name>.png`` and appends a line to
``DIR/annotations.jsonl``: the layout ``sketchify finetune-gan --data DIR`` and
``sketchify eval --goal-style DIR`` read. The HTTP and DOM contracts are in docs/annotate.md.

Use::

    items = collect_images(["frames/"])          # or items_from_shards("out/")
    store = SketchStore(AnnotateConfig(out=Path("sketches")), items)
    with make_server(store) as server:           # 127.0.0.1, a free port
        print(server.url)
        server.serve_forever()
"""

from sketchify.annotate.errors import AnnotateError
from sketchify.annotate.items import Item, collect_images, items_from_shards, safe_name
from sketchify.annotate.server import AnnotationServer, make_server
from sketchify.annotate.store import MODES, AnnotateConfig, SketchStore

__all__ = [
    "MODES",
    "AnnotateConfig",
    "AnnotateError",
    "AnnotationServer",
    "Item",
    "SketchStore",
    "collect_images",
    "items_from_shards",
    "make_server",
    "safe_name",
]
