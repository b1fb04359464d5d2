"""ROS message <-> numpy conversion for fear_ros, one small module per message family.

Modules
    ``errors``       :class:`MessageRejected` (``kind`` + message), the only error adapters raise for bad input
    ``arrays``       std_msgs ``*MultiArray`` <-> ndarray; fear-model parameter snapshots in a Float32MultiArray
    ``image``        sensor_msgs/Image <-> ndarray: (C, H, W) frame stacks and (H, W[, C]) images
    ``scalars``      reward (Float32), catastrophe flag (Bool), :class:`StepEvent` (UInt8), action (Int32/Int64)
    ``observation``  picks Image or Float32MultiArray for an observation space and converts both ways
    ``serialized``   CDR bytes (a raw subscription's) -> messages the adapters read, without rclpy's Python message

Each module writes ``array.array`` into message arrays and reads them with ``np.frombuffer``:
rclpy converts lists and ndarrays element by element (docs/topics.md). A message ``serialized`` decoded
holds numpy arrays instead, read as they are (``arrays.number_view``). None of them needs ``rclpy.init``.
"""

from msg_adapters.errors import KINDS, MessageRejected

__all__ = ["KINDS", "MessageRejected"]
