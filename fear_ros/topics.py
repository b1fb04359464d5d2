"""Topic names (relative, so a namespace per robot works; remap any of them with ``-r name:=other``)."""

OBSERVATION = "observation"  #: std_msgs/Float32MultiArray or sensor_msgs/Image, env -> fear, agent
REWARD = "reward"  #: std_msgs/Float32, env -> fear, agent
CATASTROPHE = "catastrophe"  #: std_msgs/Bool, env -> fear, agent
EPISODE_EVENT = "episode_event"  #: std_msgs/UInt8 (StepEvent), env -> fear, agent
STEP_RECORD = "step_record"  #: std_msgs/UInt8MultiArray, the four above packed in one (msg_adapters.step_record)
ENV_INFO = "env_info"  #: std_msgs/String (JSON), latched, env -> fear, agent
ACTION = "action"  #: std_msgs/Int32, agent -> env
DANGER = "danger"  #: std_msgs/Float32, one per observation, fear -> anyone
DANGER_STAMPED = "danger_stamped"  #: geometry_msgs/Vector3Stamped, the same score (x) at the observation's time
FEAR_MODEL = "fear_model"  #: std_msgs/Float32MultiArray snapshot, latched, fear -> agent
COMMAND_FEAR_MODEL = "command_fear_model"  #: std_msgs/Float32MultiArray F(s, u) snapshot, latched, fear -> shield
LABELLED_RECORD = "labelled_record"  #: std_msgs/UInt64, latched, fear -> agent: last record index labelled
DIAGNOSTICS = "/diagnostics"  #: diagnostic_msgs/DiagnosticArray, every node -> anyone (absolute: ROS convention)


def in_source(source: str, name: str) -> str:
    """Topic ``name`` of one record source (a robot namespace such as ``robot2``; ``''`` = this namespace)."""
    return f"{source}/{name}" if source else name


def join_namespace(*parts: str) -> str:
    """An absolute namespace from its parts (``('', 'robot2')`` -> ``'/robot2'``); ``''`` for the root."""
    names = [part.strip("/") for part in parts if part.strip("/")]
    return "/" + "/".join(names) if names else ""
