"""CAN side of the chassis: the MCU protocol codec, the bridge safety logic and the MCU model
(no rclpy).
"""
