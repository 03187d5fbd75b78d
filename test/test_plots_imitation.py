"""Tests of the imitation and tool-path figures: PNGs are written, bad tool paths refused."""

import numpy as np
import pytest

from coadapt_ros.plots.imitation import imitation_figures, plot_promp
from coadapt_ros.plots.tool_paths import plot_tool_paths
from coadapt_ros.promp import ProMP

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def transfers(kin, count=5, seed=0):
    """Joint trajectories (60, 7) around a fixed posture, slightly varied."""
    rng = np.random.default_rng(seed)
    base = np.array([-0.4, -0.5, -0.1, 1.3, 0.1, 0.8, 0.0])
    s = np.linspace(0.0, 1.0, 60)[:, None]
    return [base + s * rng.normal(0.3, 0.05, 7) + 0.1 * np.sin(np.pi * s) * rng.normal(1, 0.1)
            for _ in range(count)]


def test_plot_promp_and_tool_paths_write_pngs(kin, tmp_path):
    demos = transfers(kin)
    prior = ProMP(n_steps=50).fit(demos)
    cond = prior.condition(demos[0][0], demos[0][-1])
    png = plot_promp(prior, demos, tmp_path / 'sub' / 'promp.png', conditioned=cond,
                     joint_names=kin.joint_names, held_out=demos[0])
    assert png.read_bytes()[:8] == PNG_MAGIC
    png = plot_tool_paths({'prior mean': kin.fk(prior.mean()),
                           'conditioned mean': kin.fk(cond.mean())}, None, tmp_path / 'tools.png',
                          table_z=-0.1, start=kin.fk(demos[0][[0]])[0],
                          goal=kin.fk(demos[0][[-1]])[0], background=[kin.fk(d) for d in demos])
    assert png.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match="tool path 'bad' must have shape"):
        plot_tool_paths({'bad': np.zeros((5, 4))}, None, tmp_path / 'bad.png')
    with pytest.raises(ValueError, match='no tool paths'):
        plot_tool_paths({}, None, tmp_path / 'none.png')


def test_imitation_figures_hold_one_demo_out(kin, tmp_path):
    demos = transfers(kin, count=6)
    result = imitation_figures(tmp_path, demos=demos, kin=kin, held_out=2)
    assert result['promp'].is_file() and result['tool_paths'].is_file()
    assert 0.0 <= result['rmse'] < 0.2
    with pytest.raises(ValueError, match='held_out'):
        imitation_figures(tmp_path, demos=demos, kin=kin, held_out=6)
