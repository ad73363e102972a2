"""The names of the contract that are not types: the run's environment
variables (``node/src/identity.rs``), event ids and the iceoryx2 file
prefix (``node/src/services.rs``). Standard library only; checked against
``formica layout`` with the wire types."""

ENV_RUN_ID = "FORMICA_RUN_ID"
ENV_AGENT_ID = "FORMICA_AGENT_ID"
ENV_SCENARIO = "FORMICA_SCENARIO"
ENV_RUN_DIR = "FORMICA_RUN_DIR"
ENV_CHAOS = "FORMICA_CHAOS"
ENV_IPC_ROOT = "FORMICA_IPC_ROOT"
ENV_IPC_PREFIX = "FORMICA_IPC_PREFIX"

# Event ids on an agent's wake-up event and on the plant's.
WAKE_MEASUREMENT = 1
WAKE_OBSTACLES = 2
WAKE_STOP = 3
WAKE_HELLO = 4
WAKE_SENSE_DONE = 5
WAKE_AGENT_BASE = 16

FILE_PREFIX = "fm_"
