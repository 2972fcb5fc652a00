"""The live view: the contract topics and /diagnostics on a Foxglove WebSocket server, with
their ROS 2 schemas and CDR payloads, in a process of its own (docs/ros.md, *Live view*).

- :mod:`.server`: the Foxglove server (``foxglove-sdk``), ROS-free;
- :mod:`ieds_tools.live_node`: the rclpy node that feeds it, subscribing only what a client
  looks at;
- :mod:`.process`: the node as a child process, ``ieds launch --live`` and
  ``ieds replay --live``;
- :mod:`.layout`: the shipped Foxglove layout.
"""
