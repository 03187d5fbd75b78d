"""sim_node's executions: their book-keeping, contacts and the report of each.

What counts as a collision is what the planner promises: a link touching an object's body,
the tool point inside a safety zone (less ``zone_tolerance``), or a link on the table; links
inside a zone but not the body are zone intrusions, reported but not collisions unless
``zone_links_collide``.
"""

import numpy as np

from coadapt_ros.nodes import conversions as cv
from coadapt_ros.nodes.pybullet_sim import TOOL_POINT
from coadapt_ros.nodes.sim_commands import joint_name


def collision_reason(collisions):
    """Return a short text naming what collided, e.g. ``'tool point in bowl/0 zone'``."""
    parts = []
    for contact in collisions:
        what = 'tool point' if contact['link'] == TOOL_POINT else contact['link']
        if contact['object'] != 'obstacle':
            parts.append(f'{what} on table')
        elif contact.get('body_contact'):
            parts.append(f'{what} touches the {contact["ns"]}/{contact["id"]} body '
                         f'({contact["min_body_distance"]:+.4f} m)')
        else:
            parts.append(f'{what} in {contact["ns"]}/{contact["id"]} zone '
                         f'({contact["min_distance"]:+.4f} m)')
    return '; '.join(parts)


class Execution:
    """Book-keeping of one trajectory being executed (times in simulated seconds)."""

    def __init__(self, number, plan, goal, started, approach):
        self.number = number
        self.plan = plan
        self.goal = goal
        self.started = started
        self.approach = approach
        #: header.stamp (s; 0: start on receipt; ``start_ns`` in ns), the ROS-clock time it
        #: started (s, None until then) and, while it waits for its stamp, the command
        #: (times, positions, velocities) planned again from the arm's state at its start.
        self.start_stamp = 0.0
        self.start_ns = 0
        self.started_at = None
        self.command = None
        self.active_contacts = {}
        self.contacts = {}
        self.max_tracking_error = 0.0
        self.tracking_joint = None
        self.max_tool_deviation = 0.0
        self.max_link_deviation = 0.0
        self.max_effort_ratio = 0.0
        self.effort_joint = None
        self.tool_path = []
        self.min_clearance = {}
        self._executed, self._planned = [], []

    def sorted_contacts(self):
        """Return the contact-pair summaries in the order they began."""
        return sorted(self.contacts.values(), key=lambda c: c['first_time'])

    def record_clearances(self, clearances):
        """Keep the smallest tool clearance seen per obstacle key."""
        for key, value in clearances.items():
            self.min_clearance[key] = min(value, self.min_clearance.get(key, np.inf))

    def record_step(self, executed, planned, effort_ratios):
        """Keep one physics step: joint positions (7,) reached and planned, torque / limit (7,)."""
        error = np.abs(executed - planned)
        joint = int(np.argmax(error))
        if error[joint] > self.max_tracking_error:
            self.max_tracking_error, self.tracking_joint = float(error[joint]), joint
        joint = int(np.argmax(np.abs(effort_ratios)))
        if abs(effort_ratios[joint]) > self.max_effort_ratio:
            self.max_effort_ratio, self.effort_joint = float(abs(effort_ratios[joint])), joint
        self._executed.append(executed)
        self._planned.append(planned)

    def record_deviations(self, kin):
        """Measure the kept steps' tool and link deviations from the plan, then drop them.

        The deviation of a link is that of its collision spheres (``kin.collision_spheres``):
        where the executed arm is, in metres, away from where the plan puts it.
        """
        if not self._executed:
            return
        count = len(self._executed)
        chain = kin.chain_pass(np.array(self._executed + self._planned))   # one pass for both
        self._executed, self._planned = [], []
        tool = np.linalg.norm(chain.tool[:count] - chain.tool[count:], axis=-1)
        links = np.linalg.norm(chain.centres[:count] - chain.centres[count:], axis=-1)
        self.max_tool_deviation = max(self.max_tool_deviation, float(np.max(tool)))
        self.max_link_deviation = max(self.max_link_deviation, float(np.max(links)))


class ExecutionReports:
    """SimNode's monitoring of the running execution: contacts, clearances, reports (a mixin)."""

    def _monitor(self, execution, target, clearances, contacts):
        """Track the contacts of the running execution; finish it when it is done.

        ``clearances`` are the tool clearances' minima and ``contacts`` the worst contacts
        over the physics steps of this period.
        """
        elapsed = self.sim_time - execution.started
        execution.tool_path.append(self.sim.tool_position())
        execution.record_clearances(clearances)
        self._update_contacts(execution, elapsed, contacts)
        if elapsed >= execution.plan.duration + self.settle_time:
            self._finish(execution)

    def _update_contacts(self, execution, elapsed, contacts):
        """Publish contact begin/end events and keep the per-pair summary."""
        now = {}
        for contact in contacts:
            pair = (contact['object'], contact['key'], contact['link'])
            now[pair] = contact
            summary = execution.contacts.get(pair)
            if summary is None:
                summary = execution.contacts[pair] = {
                    **self._contact_fields(contact), 'first_time': elapsed,
                    'min_distance': contact['distance']}
            summary['last_time'] = elapsed
            summary['min_distance'] = min(summary['min_distance'], contact['distance'])
            if contact.get('body_distance') is not None:
                summary['min_body_distance'] = min(summary.get('min_body_distance', np.inf),
                                                   contact['body_distance'])
            # a pair counts as it was at its worst: touching the body once is a contact
            for flag in ('collision', 'zone_intrusion', 'body_contact'):
                summary[flag] = bool(summary[flag] or contact.get(flag))
            if pair not in execution.active_contacts:
                self.contacts_pub.publish(cv.status_msg(
                    'contact', event='begin', execution=execution.number, time=elapsed,
                    **self._contact_fields(contact), distance=contact['distance']))
        for pair, contact in execution.active_contacts.items():
            if pair not in now:
                self.contacts_pub.publish(cv.status_msg(
                    'contact', event='end', execution=execution.number, time=elapsed,
                    **self._contact_fields(contact)))
        execution.active_contacts = now

    @staticmethod
    def _contact_fields(contact):
        """Return the JSON fields naming a contact's object and link."""
        key = contact['key']
        return {'object': contact['object'], 'kind': contact['kind'], 'link': contact['link'],
                'ns': key[0] if key else None, 'id': key[1] if key else None,
                'collision': contact['collision'], 'zone_intrusion': contact['zone_intrusion'],
                'body_contact': bool(contact.get('body_contact'))}

    def _report(self, execution, status, reason=''):
        """Return the execution report as a dict."""
        final_error = float(np.max(np.abs(self.sim.positions() - execution.goal)))
        contacts = execution.sorted_contacts()
        collisions = [c for c in contacts if c['collision']]
        return {
            'status': status, 'execution': execution.number, 'reason': reason,
            'success': status == 'succeeded', 'collided': bool(collisions),
            'contacts': contacts, 'collisions': collisions,
            'zone_intrusions': [c for c in contacts if c['zone_intrusion']],
            'body_contacts': [c for c in contacts if c['body_contact']],
            'zone_links_collide': self.zone_links_collide,
            'body_links_collide': self.body_links_collide, 'final_error': final_error,
            'max_tracking_error': execution.max_tracking_error,
            'max_tracking_error_joint': joint_name(execution.tracking_joint),
            'max_tool_deviation': execution.max_tool_deviation,
            'max_link_deviation': execution.max_link_deviation,
            'max_effort_ratio': execution.max_effort_ratio,
            'max_effort_joint': joint_name(execution.effort_joint),
            'duration': execution.plan.duration, 'approach_time': execution.approach,
            'start_stamp': execution.start_stamp, 'started_at': execution.started_at,
            'sim_time': self.sim_time, 'tool_final': self.sim.tool_position(),
            'min_tool_clearance': [
                {'ns': key[0], 'id': key[1], 'clearance': value}
                for key, value in sorted(execution.min_clearance.items())],
        }

    def _finish(self, execution):
        """Publish the report of a completed execution and show its tool trail."""
        final_error = float(np.max(np.abs(self.sim.positions() - execution.goal)))
        collisions = [c for c in execution.sorted_contacts() if c['collision']]
        if collisions:
            status, reason = 'collided', collision_reason(collisions)
        elif final_error > self.goal_tolerance:
            status, reason = 'goal_not_reached', (f'final error {final_error:.4f} rad > '
                                                  f'{self.goal_tolerance} rad')
        else:
            status, reason = 'succeeded', ''
        report = self._report(execution, status, reason)
        self.execution_pub.publish(cv.json_msg(report))
        self.get_logger().info(f'trajectory {execution.number}: {status} {reason}')
        self.get_logger().debug(
            f'trajectory {execution.number}: final error {final_error:.5f} rad, max tracking '
            f'error {execution.max_tracking_error:.5f} rad, deviation from the plan: tool '
            f'{execution.max_tool_deviation:.5f} m, links {execution.max_link_deviation:.5f} '
            f'm, torque {execution.max_effort_ratio:.2f} x the effort limit, '
            f'{len(execution.contacts)} contact pair(s), tool clearances '
            f'{cv.to_json(report["min_tool_clearance"])}')
        figures = dict(last_execution=execution.number, last_status=status,
                       last_final_error=final_error,
                       last_max_tracking_error=execution.max_tracking_error,
                       last_max_link_deviation=execution.max_link_deviation)
        if status == 'succeeded':
            self.health.ok(f'trajectory {execution.number} succeeded', **figures)
        else:
            self.health.warn(f'trajectory {execution.number}: {status} {reason}', **figures)
        if self.trail_points > 0 and execution.tool_path:
            path = np.array(execution.tool_path)
            pick = np.linspace(0, len(path) - 1, min(self.trail_points, len(path)))
            self.sim.show_trail(path[np.round(pick).astype(int)])
        self.execution = None
