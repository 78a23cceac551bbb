"""A rerun blueprint for slipstream recordings: the braking as plots, beside the log.

rerun's MCAP importer turns each topic into an entity holding one struct column of its
fields (`/plant/truth`, `slipstream.msg.Truth:message`), which rerun plots only when told
which field to read. This blueprint tells it: λ, λ* and λ̂* in one plot, σ, μ (true and
reconstructed), the brake torque, the speed and the loop latency in others, and the
`/stack/log` text view.

    python -m slipstream_tools.blueprint slipstream.rbl        # needs rerun-sdk 0.41
    rerun mcap convert RUN.mcap --application-id slipstream -o RUN.rrd
    rerun RUN.rrd slipstream.rbl

A blueprint applies to the recordings of its application id, hence the `--application-id`.
"""

from __future__ import annotations

import sys

APPLICATION_ID = "slipstream"

# (plot title, [(entity, schema, field, legend name)]) — fields of docs/channels.md.
PLOTS = [
    ("slip", [
        ("/plant/truth", "Truth", "slip", "λ (true)"),
        ("/plant/truth", "Truth", "optimal_slip", "λ* (true)"),
        ("/estimator/estimate", "Estimate", "optimal_slip", "λ̂*"),
        ("/controller/command", "Command", "set_point", "set point"),
    ]),
    ("σ of λ̂*", [("/estimator/estimate", "Estimate", "sigma", "σ")]),
    ("friction", [
        ("/plant/truth", "Truth", "friction", "μ (true)"),
        ("/estimator/estimate", "Estimate", "friction", "μ̂"),
    ]),
    ("brake torque [N·m]", [("/controller/command", "Command", "torque_nm", "torque")]),
    ("speed [m/s]", [("/plant/truth", "Truth", "speed_mps", "v")]),
    ("loop latency [ns]", [("/stack/timing", "Timing", "loop_latency_ns", "latency")]),
]


def entities() -> list[str]:
    """Every entity path the blueprint names."""
    return sorted({e for _, series in PLOTS for e, *_ in series} | {"/stack/log"})


def build():
    """The blueprint (rerun.blueprint.Blueprint)."""
    import rerun as rr  # noqa: PLC0415
    import rerun.blueprint as rrb  # noqa: PLC0415
    from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping  # noqa: PLC0415

    def line(schema: str, field: str, name: str):
        # The plot's scalars, read from one field of the topic's struct column.
        mapping = VisualizerComponentMapping(
            target="Scalars:scalars",
            source_kind=ComponentSourceKind.SourceComponent,
            source_component=f"slipstream.msg.{schema}:message",
            selector=f".{field}",
        )
        return rr.SeriesLines(names=name).visualizer(mappings=[mapping])

    views = []
    for title, series in PLOTS:
        overrides: dict[str, list] = {}
        for entity, schema, field, name in series:
            overrides.setdefault(entity, []).append(line(schema, field, name))
        views.append(
            rrb.TimeSeriesView(
                name=title,
                origin="/",
                contents=[f"+ {entity}" for entity in overrides],
                overrides=overrides,
            )
        )
    log = rrb.TextLogView(name="/stack/log", origin="/stack/log")
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Grid(*views), log, column_shares=[3, 1]),
        collapse_panels=False,
    )


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0].startswith("-"):
        print("usage: python -m slipstream_tools.blueprint OUT.rbl", file=sys.stderr)
        return 2
    build().save(APPLICATION_ID, argv[0])
    print(f"wrote {argv[0]}: open it with a recording converted by "
          f"`rerun mcap convert RUN.mcap --application-id {APPLICATION_ID} -o RUN.rrd`")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
