"""``glovelabel review``: the mask-review and correction TUI (docs/review.md).

The session model (:mod:`.session`, with :mod:`.store`, :mod:`.journal`, :mod:`.history`,
:mod:`.suspicion`, :mod:`.render`, :mod:`.keys`) imports no Textual and is tested on its own;
:mod:`.app`, :mod:`.screens` and :mod:`.widgets` are the Textual view of it. Import the app from
``glovelabel.review.app`` (importing this package does not load Textual).
"""

from glovelabel.review.session import CarryPreview, ReviewSession, ToolState

__all__ = ["CarryPreview", "ReviewSession", "ToolState"]
