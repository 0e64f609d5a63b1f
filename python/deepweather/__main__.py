from deepweather.cli import main

main()
