"""corruptkit/torch"""
