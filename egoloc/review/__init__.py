"""`egoloc review`: check and correct localization results in the browser, and export them as annotations."""
