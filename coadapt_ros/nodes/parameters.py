"""What happens when a node's parameter is set at run time (``ros2 param set``).

Every parameter a node declares with :func:`declare` is one of:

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

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter

from coadapt_ros.learning import check_context_name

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

    A parameter declared without :func:`register` (not through :func:`declare`) counts as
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


def context_name(value):
    """Check a manipulated-kind parameter as ``task/context`` is checked.

    Not blank, printable, at most 64 characters (surrounding blanks are ignored, as on the
    topic): a weight-store key, which the learning node could otherwise never store.
    """
    check_context_name(str(value).strip(), 'the context')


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


def _range_descriptor(descriptor, default, value_range):
    """Add an integer or floating-point range to ``descriptor`` (step 0: any value)."""
    low, high = value_range
    if isinstance(default, bool):
        raise ValueError('a bool parameter cannot have a range')
    if isinstance(default, int):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                 step=1)]
    else:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high), step=0.0)]


def declare(node, name, default, description, *, value_range=None, read_only=False,
            constraints='', array_type=None, check=None, on_change=None, at_use=False):
    """Declare a parameter with a descriptor and return its (possibly overridden) value.

    A parameter that is not read-only must say how a change takes effect: ``on_change`` or
    ``at_use`` (see this module); ``check`` validates the start-up
    value and every change (a bad change is refused with the reason).

    Parameters
    ----------
    node : rclpy.node.Node
    name : str
    default : bool, int, float, str or list
        Default value; its type is the parameter's type (an int stays an int).
    description : str
        Shown by ``ros2 param describe``.
    value_range : (low, high), optional
        Inclusive range for int/float parameters, enforced by rclpy.
    read_only : bool
        Reject changes after start-up.
    constraints : str
        Free text describing further constraints.
    array_type : rclpy.parameter.Parameter.Type, optional
        Type of an array parameter whose default is an empty list (rclpy cannot infer it).
    check : callable, optional
        ``check(value)`` raises ValueError naming what is wrong with a value.
    on_change : callable, optional
        ``on_change(value)`` applies an accepted new value.
    at_use : bool
        The node reads the parameter with ``get_parameter`` at each use.

    Returns
    -------
    The parameter value.

    Raises
    ------
    ValueError
        If ``check`` rejects the start-up value.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if value_range is not None:
        _range_descriptor(descriptor, default, value_range)
    if isinstance(default, (list, tuple)) and not default:
        if array_type is None:
            raise ValueError(f'parameter {name!r}: give array_type for an empty-list default')
        parameter = node.declare_parameter(name, array_type, descriptor)
        value = [] if parameter.type_ == Parameter.Type.NOT_SET else list(parameter.value)
    else:
        parameter = node.declare_parameter(
            name, list(default) if isinstance(default, tuple) else default, descriptor)
        value = list(parameter.value) if isinstance(default, (list, tuple)) else parameter.value
    register(node, name, value, read_only=read_only, check=check, on_change=on_change,
             at_use=at_use)
    return value
