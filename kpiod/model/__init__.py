"""kpiod.model"""
