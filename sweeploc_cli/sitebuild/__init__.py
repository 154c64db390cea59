"""sitebuild"""
