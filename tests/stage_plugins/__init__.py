"""Throwaway plugins the tests register, each as a third-party package's module would be."""
