# recorder_node on a bench run (`ieds launch sim-can|hil --record NAME`), on top of
# recorder_node.yaml: the bench has no /clock (real time) and no full-rate torque_batch, so the
# recorder does not wait for publishers of those (contract v2, docs/interfaces.md).
/recorder_node:
  ros__parameters:
    expect_topics:
      - /ieds/state
      - /ieds/motor/current_abc_batch
      - /ieds/command
      - /ieds/bench/load_torque
