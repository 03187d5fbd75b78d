"""ROS 2 clients of the nodes (scripts, not nodes): start the node processes and talk to them.

:mod:`~coadapt_ros.clients.launch` starts and stops the node entry points (no rclpy);
:mod:`~coadapt_ros.clients.scripted_user` is the scripted user's ROS endpoint, shared by
``make demo`` and the system tests; :mod:`~coadapt_ros.clients.demo_loop` is the demo's co-active
loop on top of both.
"""
