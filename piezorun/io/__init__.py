"""Writers: summary tables (atomic), recordings."""
