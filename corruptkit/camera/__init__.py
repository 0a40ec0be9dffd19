"""corruptkit/camera"""
