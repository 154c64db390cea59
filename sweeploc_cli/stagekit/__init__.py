"""stagekit"""
