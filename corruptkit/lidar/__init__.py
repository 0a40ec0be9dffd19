"""corruptkit/lidar"""
