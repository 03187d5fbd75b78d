"""What happens when a node's parameter is set at run time (``ros2 param set``).

Every parameter a node declares with :func:`coadapt_ros.nodes.qos.declare` is one of:

- read-only (``read_only=True``): rclpy refuses every change after start-up;
- applied by a callback (``on_change=``): called with the new value once it is set;
- read where it is used (``at_use=True``): the node calls ``get_parameter`` at each use, so
  a change applies from the next use.

A ``check`` callable validates the start-up value (a bad one stops the node: one line, exit 2)
and every later change: the on-set callback refuses a bad value with the reason, as ROS 2
demos do with ``add_on_set_parameters_callback``. Ranges in the descriptor are enforced by
rclpy itself. :func:`unapplied` names the parameters that would be accepted and ignored.
"""

import array

from rcl_interfaces.msg import SetParametersResult

#: Parameters rclpy declares by itself (it applies use_sim_time; the other is read-only).
BUILTIN = ('use_sim_time', 'start_type_description_service')


class Rule:
    """How one parameter takes a change: ``check`` (raises ValueError) and ``on_change``."""

    def __init__(self, name, read_only, check=None, on_change=None, at_use=False):
        self.name = name
        self.read_only = bool(read_only)
        self.check = check
        self.on_change = on_change
        self.at_use = bool(at_use)

    @property
    def applied(self):
        """Return whether a change takes effect (read-only parameters cannot change)."""
        return self.read_only or self.on_change is not None or self.at_use


def plain(value):
    """Return a parameter value as plain Python (arrays as lists)."""
    if isinstance(value, (array.array, tuple)) or type(value).__name__ == 'ndarray':
        return list(value)
    return value


def rules(node):
    """Return the node's {name: Rule}; installs its set-parameter callbacks on first use."""
    table = getattr(node, '_coadapt_parameter_rules', None)
    if table is None:
        table = node._coadapt_parameter_rules = {}
        node.add_on_set_parameters_callback(lambda params: _validate(table, params))
        node.add_post_set_parameters_callback(lambda params: _apply(table, params))
    return table


def register(node, name, value, *, read_only, check=None, on_change=None, at_use=False):
    """Check a declared parameter's start-up value and record how it takes changes.

    Parameters
    ----------
    node : rclpy.node.Node
    name : str
    value : object
        The value it was declared with (after overrides).
    read_only : bool
    check : callable, optional
        ``check(value)`` raises ValueError naming what is wrong.
    on_change : callable, optional
        ``on_change(value)`` applies a new value (after it was accepted).
    at_use : bool
        The node reads the parameter at each use.

    Raises
    ------
    ValueError
        If ``check`` rejects the start-up value ("parameter <name>: <why>").
    """
    if check is not None:
        try:
            check(plain(value))
        except ValueError as error:
            raise ValueError(_reason(name, error)) from None
    rules(node)[name] = Rule(name, read_only, check, on_change, at_use)


def _reason(name, error):
    """Return ``'<name> <why>'`` (the why alone if it names the parameter already)."""
    text = str(error)
    return text if text.startswith(name) else f'{name} {text}'


def _validate(table, params):
    """On-set callback: refuse the whole change if any value fails its check."""
    for param in params:
        rule = table.get(param.name)
        if rule is None or rule.check is None:
            continue
        try:
            rule.check(plain(param.value))
        except ValueError as error:
            return SetParametersResult(successful=False, reason=_reason(param.name, error))
    return SetParametersResult(successful=True)


def _apply(table, params):
    """Post-set callback: hand each accepted value to its ``on_change``."""
    for param in params:
        rule = table.get(param.name)
        if rule is not None and rule.on_change is not None:
            rule.on_change(plain(param.value))


def unapplied(node):
    """Return the names of the node's parameters a change would be accepted and ignored for.

    A parameter declared without :func:`register` (not through ``qos.declare``) counts as
    unapplied unless it is read-only.
    """
    table = getattr(node, '_coadapt_parameter_rules', {})
    names = []
    for name in node._parameters:
        if name in BUILTIN:
            continue
        rule = table.get(name)
        if rule is None:
            if not node.describe_parameter(name).read_only:
                names.append(name)
        elif not rule.applied:
            names.append(name)
    return sorted(names)


def one_of(choices):
    """Return a check that accepts only the strings in ``choices``."""
    choices = tuple(choices)

    def check(value):
        if value not in choices:
            raise ValueError(f'must be one of {", ".join(choices)}; got {value!r}')
    return check


def non_empty(value):
    """Check that a string parameter is not blank."""
    if not str(value).strip():
        raise ValueError('must not be empty')


def finite_vector(length, low=None, high=None):
    """Return a check for a list of ``length`` finite numbers, each in [low, high] if given."""
    def check(value):
        values = list(value)
        if len(values) != length:
            raise ValueError(f'needs {length} numbers, got {len(values)}')
        for v in values:
            if not isinstance(v, (int, float)) or v != v or v in (float('inf'), float('-inf')):
                raise ValueError(f'needs finite numbers, got {values}')
            if (low is not None and v < low) or (high is not None and v > high):
                raise ValueError(f'values must lie in [{low}, {high}], got {values}')
    return check
