"""imitation_node's parameters: where the demonstrations are and how the ProMP is learned.

Declared here, apart from the node, so that tests and tools can expand a ``demonstrations``
value (:func:`expand_sources`) and learn the same ProMP the node learns.
"""

from coadapt_ros.demonstrations import default_demonstrations_dir, learn_imitation
from coadapt_ros.nodes import parameters

SHIPPED = 'shipped'


def expand_sources(entries):
    """Return the demonstration paths named by a ``demonstrations`` parameter value.

    Parameters
    ----------
    entries : sequence of str
        Paths of rosbag2 folders, Baxter CSV files or folders of them; the word ``shipped``
        stands for the demonstrations that ship with the package; empty strings are ignored.

    Returns
    -------
    list of str
        The paths, ``shipped`` expanded; the shipped set when nothing else is named.
    """
    paths = [str(e).strip() for e in entries if str(e).strip()]
    if not paths:
        paths = [SHIPPED]
    return [str(default_demonstrations_dir()) if p == SHIPPED else p for p in paths]


def declare_imitation_parameters(node, on_noise_change=None):
    """Declare ``demonstrations``, ``n_basis``, ``n_steps`` and ``condition_noise`` on ``node``.

    The first three are read-only (the ProMP is learned once); a change of
    ``condition_noise`` is applied by ``on_noise_change(value)`` if given, else read at each
    use.
    """
    declare = parameters.declare
    declare(node, 'demonstrations', [SHIPPED],
            'rosbag2 folders of joint_states, Baxter joint-recorder CSV files, or folders of '
            f'them; "{SHIPPED}" stands for the demonstrations installed with the package',
            read_only=True)
    declare(node, 'n_basis', 10, 'Gaussian basis functions per joint',
            value_range=(2, 100), read_only=True)
    declare(node, 'n_steps', 200, 'points T of the imitation trajectories',
            value_range=(2, 10000), read_only=True)
    declare(node, 'condition_noise', 1e-6,
            'observation noise variance of start and goal (rad^2)', value_range=(1e-12, 1.0),
            on_change=on_noise_change, at_use=on_noise_change is None)


def learn_node_imitation(node):
    """Return ``(model, paths)``: the ProMP learned from ``node``'s imitation parameters.

    Raises
    ------
    ValueError or OSError
        The demonstrations cannot be loaded or learned from.
    """
    paths = expand_sources(node.get_parameter('demonstrations').value)
    # trimming and covariance regularisation chosen by held-out conditioning error
    model = learn_imitation(paths, n_basis=node.get_parameter('n_basis').value,
                            n_steps=node.get_parameter('n_steps').value)
    return model, paths
