"""Per-seed report figures stay readable with many seeds (the mechanism grid has 16 a panel):
a colour each, and the legend beside the axes instead of over the lines."""

from __future__ import annotations

from sorl.experiments.report import figures


def test_few_seeds_keep_the_house_colours() -> None:
    assert [figures._seed_colour(k, 5) for k in range(5)] == figures._COLOURS[:5]


def test_sixteen_seeds_get_sixteen_colours() -> None:
    colours = [figures._seed_colour(k, 16) for k in range(16)]
    assert len(set(colours)) == 16
    assert all(c.startswith("#") and len(c) == 7 for c in colours)


def test_many_seeds_put_the_legend_beside_the_axes() -> None:
    plt = figures._plt()
    fig, (few, many) = plt.subplots(1, 2)
    for ax, n in ((few, 3), (many, 16)):
        for k in range(n):
            ax.plot([0, 1], [k, k], label=f"seed {k}", color=figures._seed_colour(k, n))
        figures._seed_legend(ax, n)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    inside = few.get_window_extent(r)
    assert inside.contains(*few.get_legend().get_window_extent(r).p0)
    box, leg = many.get_window_extent(r), many.get_legend().get_window_extent(r)
    assert leg.x0 >= box.x1  # wholly to the right of the data
    plt.close(fig)
