"""Intel RealSense cameras through pyrealsense2 (imported lazily: it needs the system libusb)."""
