"""lfkernels"""
