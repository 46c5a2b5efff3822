"""tools/paper_figures.py: the running mean of Figs. 4-5 and the panels of Figs. 6-7."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_tool():
    spec = importlib.util.spec_from_file_location("paper_figures_tool", ROOT / "tools" / "paper_figures.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


pf = load_tool()


def test_running_mean_is_the_mean_of_the_previous_ten_episodes():
    x = np.random.default_rng(0).normal(size=37)
    expected = [x[max(0, i - 9) : i + 1].mean() for i in range(len(x))]
    np.testing.assert_allclose(pf.running_mean(x, 10), expected, rtol=1e-12)


def test_position_panels_show_the_mean_the_best_and_four_of_the_final_100():
    rng = np.random.default_rng(1)
    positions = [np.cumsum(rng.normal(size=(int(n), 3)), axis=0) for n in rng.integers(40, 60, size=150)]
    returns = rng.normal(size=150)
    fig = pf.episode_positions(positions, returns, "test", seed=2)
    axes = fig.axes
    assert len(axes) == 6
    n = int(round(np.mean([len(p) for p in positions])))
    assert len(axes[0].lines[0].get_ydata()) == n  # the mean over the first n steps
    best = int(np.argmax(returns))
    np.testing.assert_array_equal(axes[1].lines[2].get_ydata(), positions[best][:, 2])
    shown = [int(ax.get_title().split("#")[1].split(" ")[0]) - 1 for ax in axes[2:]]
    assert len(set(shown)) == 4 and all(i >= 50 for i in shown)  # from the final 100 of 150
    pf.plt.close(fig)


def test_sensitivity_figure_labels_each_point_with_its_successes(tmp_path):
    summary = [
        {"label": "a", "success_fraction": "1.0", "runs": "3", "wall_s_median": "5", "wall_s_q25": "4", "wall_s_q75": "6"},
        {"label": "b", "success_fraction": "0.3333333333333333", "runs": "3", "wall_s_median": "", "wall_s_q25": "", "wall_s_q75": ""},
    ]  # fmt: skip
    fig = pf.sensitivity(summary, 1.0, "t")
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == ["3/3", "1/3"]
    path = pf.save(fig, tmp_path / "s.png")
    assert path.stat().st_size < 200_000


@pytest.mark.parametrize("n", [5, 150])
def test_episode_reward_figure_zooms_on_the_last_100(n):
    returns = -np.arange(n, dtype=float)
    fig = pf.episode_rewards(returns, "t")
    right = fig.axes[1].lines[0].get_xdata()
    assert right[0] == max(1, n - 99) and right[-1] == n
    pf.plt.close(fig)
