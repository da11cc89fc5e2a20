"""flexarm"""
