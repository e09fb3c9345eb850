"""The status bar: shard, frame k/N, status, per-class pixel counts, tool and brush size,
saved state, reviewed counts and throughput, and the current frame's suspicion score with
its reasons."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from glovelabel.masks import class_counts
from glovelabel.review.render import VIEW_NAMES, ViewOptions
from glovelabel.review.session import ReviewSession
from glovelabel.shards import Status

CLASS_NAMES = {0: "background", 1: "left", 2: "right"}
STATUS_STYLE = {Status.UNREVIEWED: "yellow", Status.ACCEPTED: "green", Status.REJECTED: "red",
                Status.EDITED: "cyan"}


class StatusBar(Static):
    DEFAULT_CSS = "StatusBar { height: auto; max-height: 6; background: $panel; padding: 0 1; }"

    def show(self, session: ReviewSession, options: ViewOptions, note: str = "") -> None:
        self.update(status_text(session, options, note))


def status_text(s: ReviewSession, options: ViewOptions, note: str = "") -> Text:
    """The three lines of the status bar (also what the tests read)."""
    ref, st = s.current, s.state()
    status = s.status()
    counts = class_counts(s.labels())
    place, shown = s.order_position()
    flt = "all" if s.filter is None else ",".join(Status(c).label for c in sorted(s.filter))
    t = Text()
    t.append(f"{st.path.name} ", style="bold")
    t.append(f"frame {s.position + 1}/{len(s.frames)} (#{ref.index} in shard, source {int(st.shard.source_index[ref.index])})  ")
    t.append(f"{status.label}", style=f"bold {STATUS_STYLE[status]}")
    if status == Status.REJECTED and s.reason():
        t.append(f" ({s.reason()}: {st.reasons.get(s.reason(), '?')})", style="red")
    t.append(f"  L {counts[1]} px  R {counts[2]} px")
    saved = "read-only" if st.read_only else ("drawing…" if s.stroking else
                                              f"saved (journal, {s.pending} to merge)" if s.pending else "saved")
    t.append(f"  [{saved}]", style="bold magenta" if st.read_only else "green")
    t.append("\n")
    tool = s.tool
    t.append(f"tool {tool.tool} {CLASS_NAMES[tool.cls]} r={tool.radius}px"
             f"{' overwrite' if tool.overwrite else ''}  view {VIEW_NAMES[options.view]}"
             f"{' outline' if options.outline else f' {options.opacity:.0%}'} x{options.zoom}  "
             f"order {'worst first' if s.order == 'suspicion' else 'frames'} ({place}/{shown}, filter {flt})  ")
    c = s.counts()
    reviewed = len(s.frames) - c["unreviewed"]
    t.append(f"reviewed {reviewed}/{len(s.frames)} (a {c['accepted']} e {c['edited']} r {c['rejected']})  "
             f"{s.throughput():.0f} frames/min")
    t.append("\n")
    sus = s.suspicion()
    t.append(f"suspicion {sus.score:.2f}: {sus.explain()}", style="yellow" if sus.score >= 1 else "dim")
    if note:
        t.append(f"  | {note}", style="bold")
    return t
